"""Training samples: 10 fps frame picking, curve over-sampling, and a split that never shares a recording."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pilotnet.training.samples import (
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


def write_drive(path, n=30, fps=30.0, speed=8.0, calibration=None):
    """A tiny real MCAP drive: a gradient image that moves with the frame index, steering i/1000."""
    from pilotnet.logs.writer import RecordingWriter

    meta = {}
    if calibration is not None:
        meta["calibration"] = calibration
    with RecordingWriter(path, metadata=meta) as w:
        for i in range(n):
            img = np.zeros((90, 160, 3), np.uint8)
            img[..., 0] = (np.arange(160)[None, :] + 3 * i) % 256
            img[45:, :, 1] = 120 + 60 * np.sin(np.arange(160) / 7.0)[None, :]
            img[..., 2] = (np.arange(90)[:, None] * 2) % 256
            w.add_frame(int(i * 1e9 / fps), img, steering=i / 1000, speed=speed)
    return path


def test_recording_samples_pairs_each_view_with_its_corrected_label(tmp_path):
    """10 fps frames, each with two shifted views whose label implies the shift that made the image."""
    from pilotnet.logs.reader import open_recording
    from pilotnet.model.preprocess import Roi, to_network_input
    from pilotnet.training.augment import AugmentRange, CameraModel, viewpoint_transform
    from pilotnet.training.samples import camera_of, recording_samples

    cam = CameraModel.from_fov(160, 90, 60, 1.4, 0.05)
    path = write_drive(tmp_path / "d.mcap", calibration=cam.to_dict())
    roi = Roi(0.0, 0.4, 1.0, 0.6)
    with open_recording(path) as rec:
        assert camera_of(rec) == cam
        s = recording_samples(
            rec, roi, augment_per_frame=2, augment_range=AugmentRange(0.5, 0.0), seed=4
        )
        assert len(s) == 10 * 3 and s.group_names == [str(rec.path)]
        assert s.views.tolist() == [0, 1, 1] * 10
        assert torch.equal(s.recorded_only().labels, s.labels[::3])
        L = 8.0 * 2.0  # speed from the steering messages, 2 s
        for k in range(10):
            frame = 3 * k
            orig = s.labels[3 * k].item()
            assert orig == pytest.approx(frame / 1000, abs=1e-6)
            img = rec.image(frame)
            assert torch.equal(
                s.inputs[3 * k], to_network_input(img, roi)[0].round().to(torch.uint8)
            )
            for j in (1, 2):
                d = (
                    (s.labels[3 * k + j].item() - orig) * L**2 / 6
                )  # positive left steering: +6d/L^2
                assert abs(d) <= 0.5 + 1e-4
                want = to_network_input(viewpoint_transform(img, cam, d, 0.0), roi)[0]
                diff = (s.inputs[3 * k + j].float() - want).abs()
                assert diff.mean() < 1.0  # float32 label round trip moves d by micrometres
        again = recording_samples(
            rec, roi, augment_per_frame=2, augment_range=AugmentRange(0.5, 0.0), seed=4
        )
        assert torch.equal(again.labels, s.labels)
        segs = recording_samples(rec, roi, augment_per_frame=0, segment_s=0.5)
        assert segs.groups.tolist() == [0] * 5 + [1] * 5 and len(segs.group_names) == 2


def test_camera_of_a_log_without_calibration_guesses_a_60_degree_lens(tmp_path):
    """No intrinsics: focal length from a 60 degree horizontal field of view, level camera at 1.4 m."""
    import math as _m

    from pilotnet.logs.reader import open_recording
    from pilotnet.training.samples import camera_of

    with open_recording(write_drive(tmp_path / "d.mcap", n=3)) as rec:
        cam = camera_of(rec, pitch_rad=0.1)
    assert cam.fx == pytest.approx(80 / _m.tan(_m.radians(30)))
    assert (cam.cx, cam.cy, cam.mount_height_m, cam.pitch_rad) == (80, 45, 1.4, 0.1)


def test_smoothed_steering_spreads_a_keyboard_pulse_by_the_gaussian():
    """A one-frame pulse at 10 Hz smoothed by sigma 0.1 s: at the pulse 1 / sum(exp(-k^2 / 2))
    over the 7 frames within 3 sigma, one frame away exp(-1/2) times that; a constant stays."""
    from pilotnet.training.samples import smooth_steering

    t = np.arange(21, dtype=np.int64) * 100_000_000  # 10 Hz
    y = np.zeros(21)
    y[10] = 1.0
    out = smooth_steering(t, y, 0.1)
    norm = sum(math.exp(-(k**2) / 2) for k in range(-3, 4))
    assert out[10] == pytest.approx(1 / norm)
    assert out[11] == pytest.approx(math.exp(-0.5) / norm)
    assert out[14] == pytest.approx(0.0) and out[0] == 0.0
    assert np.allclose(smooth_steering(t, np.full(21, 0.02), 0.3), 0.02)
    assert np.array_equal(smooth_steering(t, y, 0.0), y)


def test_smoothed_steering_leaves_frames_without_a_value_out_of_every_mean():
    """NaN (a frame with no steering) stays NaN and weighs nothing in its neighbours' means."""
    from pilotnet.training.samples import smooth_steering

    t = np.arange(9, dtype=np.int64) * 100_000_000
    y = np.full(9, 0.01)
    y[4] = np.nan
    out = smooth_steering(t, y, 0.2)
    assert np.isnan(out[4])
    assert np.allclose(np.delete(out, 4), 0.01)
