"""A small rebuild of the shipped model (`rebuild_shipped` with few worlds and steps) lands its
evaluation within stated bounds: what a rebuild on another machine can promise, where exact
weights cannot be (float sums in another order give other weights).

The bounds come from rebuilds of SMALL with seeds 0 to 3 (seeds 0 and 2 on two threads, seed 0
also on one, which gave the same numbers): validation MAE 0.01288 to 0.01339 1/m and RMSE 0.01657
to 0.01699 1/m over the two validation worlds. Another seed changes the initial weights and every
batch, a far larger change than another machine's rounding; the bounds are those seeds' range
widened by SPREAD_MARGIN of its ends. 150 steps on 240 samples does not yet beat predicting a
constant on unseen worlds (MAE 0.01157, RMSE 0.01554): this checks that the recipe's numbers land
where they did, the full recipe's closed-loop evaluation is in pilotnet/weights/.
"""

from __future__ import annotations

import csv
import hashlib

import pytest
import torch

from pilotnet.model.checkpoint import load_checkpoint
from pilotnet.training.shipped import ShipRecipe, rebuild_shipped

SMALL = ShipRecipe(
    train_worlds=6,
    extra_mixed_worlds=0,
    frames_per_world=20,
    shifted_views=1,
    val_worlds=2,
    val_frames_per_world=10,
    road_m=300.0,
    steps=150,
    batch_size=32,
    dagger_worlds=0,  # the bounds below were measured without DAgger,
    view_shift_m=1.0,  # with views shifted by up to 1 m and 6 degrees
    view_yaw_deg=6.0,
    activation_l1=0.2,  # and this penalty
)
SPREAD_MARGIN = 0.1  # of the range's ends, each side
VAL_MAE = (0.01288, 0.01339)  # 1/m, the seeds' range
VAL_RMSE = (0.01657, 0.01699)


def within(value: float, bounds: tuple[float, float]) -> bool:
    lo, hi = bounds
    return lo * (1 - SPREAD_MARGIN) <= value <= hi * (1 + SPREAD_MARGIN)


@pytest.fixture(scope="module")
def small_rebuild(tmp_path_factory):
    out = tmp_path_factory.mktemp("rebuild")
    shipped = out / "weights" / "pilotnet.pt"
    shipped.parent.mkdir()
    shipped.write_bytes(b"the shipped file")
    threads = torch.get_num_threads()
    torch.set_num_threads(min(2, threads))
    try:
        path = rebuild_shipped(
            out=out / "run", recipe=SMALL, seed=0, progress=False, workers=1, shipped=shipped
        )
    finally:
        torch.set_num_threads(threads)
    rows = list(csv.DictReader(open(out / "run" / "losses.csv")))
    return path, rows, shipped


def test_a_small_rebuilds_evaluation_lands_within_bounds(small_rebuild):
    path, rows, _ = small_rebuild
    last = rows[-1]
    assert int(last["step"]) == SMALL.steps
    assert within(float(last["val_mae"]), VAL_MAE), last
    assert within(float(last["val_rmse"]), VAL_RMSE), last
    ck = load_checkpoint(path)
    assert ck.provenance["recipe"] == SMALL.to_dict()
    assert ck.provenance["final_val"]["val_mae"] == pytest.approx(float(last["val_mae"]))


def test_a_rebuild_leaves_the_shipped_file_as_it_was(small_rebuild):
    path, _, shipped = small_rebuild
    assert (
        hashlib.sha256(shipped.read_bytes()).digest()
        == hashlib.sha256(b"the shipped file").digest()
    )
    assert list(shipped.parent.iterdir()) == [shipped]
    assert path.name == "pilotnet.pt" and path.parent.name == "run"
