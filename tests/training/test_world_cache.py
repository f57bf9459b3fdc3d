"""The rebuild's world cache holds plain arrays: a planted pickle is never run, a foreign or
broken file is a cache miss with a note, and a cached world loads back bit for bit."""

from __future__ import annotations

import pickle

import numpy as np
import torch

from pilotnet.training import shipped
from pilotnet.training.samples import SampleSet

TINY = shipped.ShipRecipe(
    train_worlds=1,
    extra_mixed_worlds=0,
    frames_per_world=2,
    shifted_views=0,
    val_worlds=1,
    val_frames_per_world=2,
    road_m=200.0,
    dagger_worlds=0,
)


class Plant:
    """Unpickling this runs code: it writes the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('ran')",))


def test_a_planted_pickle_in_the_cache_is_not_run(tmp_path, capsys):
    """Pickles under the cache's names (this version's .npz and the old .pt) never execute; the
    worlds are rendered again, a note names the file."""
    cache = tmp_path / "worlds"
    cache.mkdir()
    marker = tmp_path / "pwned"
    for job in shipped._jobs(TINY):
        name = shipped._cache_name(job)
        (cache / name).write_bytes(pickle.dumps(Plant(marker)))
        torch.save(Plant(marker), cache / name.replace(".npz", ".pt"))
    train_set, val_set = shipped.generate(TINY, workers=1, progress=False, cache_dir=cache)
    assert not marker.exists()
    assert len(train_set) == 2 and len(val_set) == 2
    err = capsys.readouterr().err
    assert "not a world-samples cache file" in err and "rendering that world again" in err
    assert "2 old .pt cache files ignored (not loaded: they are pickles)" in err
    again, _ = shipped.generate(TINY, workers=1, progress=False, cache_dir=cache)
    assert torch.equal(again.inputs, train_set.inputs)  # the planted files were replaced
    assert "not a world-samples cache file" not in capsys.readouterr().err


def test_a_cached_world_loads_back_bit_for_bit(tmp_path):
    rng = np.random.default_rng(0)
    s = SampleSet(
        torch.from_numpy(rng.integers(0, 256, (3, 3, 66, 200), dtype=np.uint8)),
        torch.tensor([0.01, -0.02, 0.0]),
        torch.tensor([1.0, 2.0, 0.5]),
        np.array([0, 0, 1]),
        ["grass-edge/seed0", "b"],
        np.array([0, 1, 0], np.int8),
    )
    path = tmp_path / "w.npz"
    shipped.save_world_cache(path, s)
    back = shipped.load_world_cache(path)
    assert torch.equal(back.inputs, s.inputs) and torch.equal(back.labels, s.labels)
    assert torch.equal(back.weights, s.weights) and back.group_names == s.group_names
    np.testing.assert_array_equal(back.groups, s.groups)
    np.testing.assert_array_equal(back.views, s.views)


def test_a_truncated_or_foreign_npz_is_a_cache_miss(tmp_path):
    import pytest

    good = tmp_path / "good.npz"
    s = SampleSet.empty()
    shipped.save_world_cache(good, s)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:50])
    other = tmp_path / "other.npz"
    np.savez(other, inputs=np.zeros(3))
    for bad in (cut, other):
        with pytest.raises(ValueError, match="not a world-samples cache file"):
            shipped.load_world_cache(bad)
