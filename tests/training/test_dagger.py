"""DAgger: the states a model drives into, labelled with the driver's return to the lane centre."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("pilotnet.sim.render")

from app_helpers import Constant  # noqa: E402

from pilotnet.errors import PilotNetError  # noqa: E402
from pilotnet.sim.camera import Camera  # noqa: E402
from pilotnet.sim.road import Centreline  # noqa: E402
from pilotnet.sim.world import Lighting, RoadStyle, World  # noqa: E402
from pilotnet.training.samples import VIEW_DRIVEN  # noqa: E402
from pilotnet.training.shipped import ShipRecipe, check_dagger, rebuild_shipped  # noqa: E402
from pilotnet.training.simdrives import driven_samples, lane_label  # noqa: E402

SMALL = Camera(width=96, height=54)


def straight(length: float = 200.0, speed: float = 10.0) -> World:
    ds = 0.25
    cl = Centreline.from_curvature(np.zeros(int(length / ds) + 1), ds)
    return World(cl, RoadStyle(), Lighting(), speed_mps=speed)


def test_driven_samples_are_labelled_from_the_state_the_model_drove_into():
    """A constant left turn k on a straight road: after driving a metres of arc the car is
    (1 - cos(k a)) / k left of the centre, heading k a left; each kept frame's label is the 2 s
    return from exactly there, and an intervention puts the car back on the centre."""
    k, v, every = 0.01, 10.0, 3
    got = driven_samples(
        Constant(k), straight(speed=v), SMALL, SMALL.default_roi(), every, 10.0, jpeg_quality=None
    )
    # The drive: 15 m .. 140 m at 1 m per frame, the first frame at the start; the offset passes
    # 1 m after sqrt(2 / k) = 14.1 m of arc (the check after 15 frames), and restarts from 0.
    per = next(n for n in range(1, 100) if (1 - math.cos(k * n)) / k > 1.0)
    want = []
    for frame in range(0, len(got) * every, every):
        a = frame % per  # metres of arc since the last put-back
        want.append(lane_label(0.0, (1 - math.cos(k * a)) / k, k * a, v))
    assert len(got) == 42  # 125 or 126 frames (off centre, s runs a little slower)
    assert got.labels.numpy() == pytest.approx(np.asarray(want, np.float32), abs=2e-5)
    assert set(got.views.tolist()) == {VIEW_DRIVEN} and got.inputs.dtype == torch.uint8
    assert got.labels.min() < -0.005  # well off the centre it is told to steer back hard


def test_a_model_on_the_centre_of_a_straight_road_is_labelled_straight():
    got = driven_samples(
        Constant(0.0), straight(), SMALL, SMALL.default_roi(), 5, jpeg_quality=None
    )
    assert len(got) == 25 and got.labels.abs().max() < 1e-9


@pytest.mark.parametrize(
    "change, text",
    [
        (dict(dagger_worlds=301), "expected 1 to 300"),
        (dict(dagger_worlds=2, dagger_after_steps=150), "expected 1 to 149"),
        (dict(dagger_worlds=2, dagger_after_steps=100, dagger_every=0), "expected >= 1"),
        (dict(dagger_worlds=2, dagger_after_steps=100, dagger_scenarios=("moon",)), "moon; known"),
        (dict(dagger_worlds=2, dagger_after_steps=100, dagger_scenarios=()), "none given"),
    ],
)
def test_dagger_settings_that_cannot_run_are_refused_at_once(change, text):
    r = ShipRecipe(**{**ShipRecipe(steps=150).to_dict(), **change})
    with pytest.raises(PilotNetError, match=text):
        check_dagger(r)


def test_a_small_rebuild_with_dagger_adds_the_driven_frames_and_trains_to_the_end(tmp_path):
    """Training stops at the DAgger step, the model drives its world, the frames join the
    training set and the run resumes to its last step; the driven world is cached."""
    from pilotnet.model.checkpoint import load_checkpoint

    r = ShipRecipe(
        train_worlds=2, extra_mixed_worlds=0, frames_per_world=10, shifted_views=1,
        val_worlds=1, val_frames_per_world=5, road_m=200.0, steps=40, batch_size=16,
        dagger_worlds=1, dagger_after_steps=20, dagger_every=5,
    )  # fmt: skip
    shipped = tmp_path / "shipped.pt"
    path = rebuild_shipped(tmp_path / "run", recipe=r, progress=False, workers=1, shipped=shipped)
    from pilotnet.training.shipped import load_world_cache

    prov = load_checkpoint(path).provenance
    (cached,) = (tmp_path / "run" / "worlds").glob("driven-*.npz")
    driven = len(load_world_cache(cached))
    # The first DAgger scenario, no-markings-parked-cars, drives at 9 m/s: 125 m is about 139
    # frames, every 5th kept; 2 worlds x 10 frames x 2 views before
    assert 25 <= driven <= 30 and prov["train_samples"] == 40 + driven
    assert "no-markings-parked-cars" in prov["dagger_worlds"]
    assert "seeds 200..200" in prov["dagger_worlds"] and "dagger_seconds" in prov
    assert not shipped.exists()


def test_dagger_samples_are_cached_in_a_new_folder_and_read_back(tmp_path):
    """The driven worlds go to a cache folder that did not exist; a second call reads them."""
    from pilotnet.training.shipped import dagger_samples

    r = ShipRecipe(
        road_m=160.0, render_width=96, render_height=54, dagger_worlds=1, dagger_every=10
    )
    cache = tmp_path / "new" / "worlds"
    first = dagger_samples(Constant(0.0), r, 1, False, cache)
    assert len(list(cache.glob("driven-*.npz"))) == 1 and len(first) > 0
    again = dagger_samples(Constant(0.5), r, 1, False, cache)  # another model: the cache is used
    assert torch.equal(again.inputs, first.inputs) and torch.equal(again.labels, first.labels)


@pytest.mark.parametrize(
    "n, share, want",
    [(6, 0.0, []), (6, 0.5, [1, 3, 5]), (6, 1.0, [0, 1, 2, 3, 4, 5]), (8, 0.25, [3, 7])],
)
def test_dusk_worlds_are_spread_evenly_over_the_dagger_worlds(n, share, want):
    from pilotnet.training.shipped import dusk_worlds

    assert [k for k, dusk in enumerate(dusk_worlds(n, share)) if dusk] == want


def test_a_dagger_world_at_dusk_is_the_same_road_lit_at_dusk_and_cached_apart(tmp_path):
    """The dusk share changes the light of the chosen worlds only, and their cache name, so a
    cache driven in their own light is never read for them."""
    from pilotnet.training import shipped

    r = ShipRecipe(
        road_m=160.0, render_width=96, render_height=54, dagger_worlds=2, dagger_every=10,
        dagger_scenarios=("grass-edge",), dagger_dusk_share=0.5,
    )  # fmt: skip
    plain, dusk = shipped._dagger_jobs(r)
    assert (plain[-1], dusk[-1]) == (False, True)
    names = {shipped._dagger_cache_name(j) for j in (plain, dusk)}
    assert "-dusk-" in shipped._dagger_cache_name(dusk) and len(names) == 2
    assert "-dusk" not in shipped._dagger_cache_name(plain)
    lit = shipped._dagger_job_world(dusk)
    from pilotnet.sim.scenarios import make_world

    drawn = make_world("grass-edge", dusk[1], 160.0)
    assert lit.lighting.name == "dusk" and drawn.style == lit.style
    assert [t.s for t in drawn.statics] == [t.s for t in lit.statics]
    assert "1 of them at dusk" in shipped._provenance(r)["dagger_worlds"]


def test_a_dusk_share_outside_0_to_1_is_refused():
    r = ShipRecipe(steps=150, dagger_worlds=2, dagger_after_steps=100, dagger_dusk_share=1.5)
    with pytest.raises(PilotNetError, match="dusk share: 1.5, expected 0 to 1"):
        check_dagger(r)
