"""Training samples: 10 fps frame picking, curve over-sampling, and a split that never shares a recording."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pilotnet.dataset import (
    SampleSet,
    concat,
    curve_weights,
    sample_at_fps,
    segment_ids,
    split_by_group,
    split_groups,
)


def samples(n: int, group: int, name: str) -> SampleSet:
    x = torch.full((n, 3, 66, 200), group, dtype=torch.uint8)
    return SampleSet(
        x, torch.arange(n, dtype=torch.float32), torch.ones(n), np.zeros(n, np.int64), [name]
    )


def test_30fps_log_is_sampled_every_third_frame():
    """A 30 fps log gives frames 0, 3, 6, ...; a 5 fps log keeps every frame."""
    t30 = (np.arange(90) * 1e9 / 30).astype(np.int64)
    assert sample_at_fps(t30, 10).tolist() == list(range(0, 90, 3))
    t5 = (np.arange(20) * 2e8).astype(np.int64)
    assert sample_at_fps(t5, 10).tolist() == list(range(20))


def test_jittery_25fps_log_picks_the_frame_nearest_each_tenth_of_a_second():
    """Brute force: for every 100 ms grid time, the index of the nearest timestamp."""
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.03, 0.05, 200) * 1e9).astype(np.int64)
    got = sample_at_fps(t, 10)
    grid = np.arange(t[0], t[-1] + 1, 1e8)
    want = sorted({int(np.argmin(np.abs(t - g))) for g in grid})
    assert got.tolist() == want
    assert sample_at_fps([], 10).tolist() == []
    assert sample_at_fps([5], 10).tolist() == [0]


def test_curve_weights_raise_the_share_of_curves():
    """900 straight frames and 100 curve frames: with weights, curves get max_ratio times their share."""
    steer = np.r_[np.zeros(900), np.full(100, 0.05)]
    w = curve_weights(steer, bins=10, max_ratio=4.0)
    assert w.mean() == pytest.approx(1.0)
    # Per-bin weights 1/900 and 1/100 (ratio 9) are clipped to ratio 4: curves 400/(900+400) of the mass.
    assert w[900:].sum() / w.sum() == pytest.approx(400 / 1300)
    balanced = curve_weights(steer, bins=10, max_ratio=100.0)
    assert balanced[900:].sum() / balanced.sum() == pytest.approx(0.5)
    assert np.all(curve_weights(np.zeros(5)) == 1)


def test_split_keeps_each_recording_on_one_side():
    """Every group lands wholly in train or validation; both sides are non-empty; seeded."""
    s = concat([samples(5, i, f"rec{i}") for i in range(6)])
    assert s.group_names == [f"rec{i}" for i in range(6)]
    tr, va = split_by_group(s, 0.34, seed=1)
    assert len(tr) + len(va) == 30 and len(va) == 10
    assert not set(tr.groups) & set(va.groups)
    # Each sample's pixels carry its group id: nothing got mixed up in subsetting.
    for part in (tr, va):
        assert all(int(part.inputs[i, 0, 0, 0]) == part.groups[i] for i in range(len(part)))
    assert split_groups(s.group_names, 0.34, 1) == split_groups(s.group_names, 0.34, 1)
    with pytest.raises(ValueError, match=">= 2"):
        split_groups(["only"], 0.2)


def test_segments_split_a_single_long_log():
    """segment_ids cuts a 95 s log into 30 s pieces 0, 0, ..., 3."""
    t = (np.arange(0, 95, 0.5) * 1e9).astype(np.int64)
    ids = segment_ids(t, 30.0)
    assert ids[0] == 0 and ids[-1] == 3 and np.all(np.diff(ids) >= 0)
    assert int((ids == 1).sum()) == 60


def test_sampleset_checks_shapes():
    """Wrong dtype or mismatched lengths are refused."""
    with pytest.raises(ValueError, match="uint8"):
        SampleSet(torch.zeros(2, 3, 66, 200), torch.zeros(2), torch.ones(2), np.zeros(2))
    with pytest.raises(ValueError, match="same length"):
        SampleSet(
            torch.zeros(2, 3, 66, 200, dtype=torch.uint8),
            torch.zeros(3),
            torch.ones(2),
            np.zeros(2),
        )
