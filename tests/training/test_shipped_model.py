"""The shipped model on the bundled road-world drives: it steers, and VisualBackProp explains it.

A guard on the artifact, not on code: retraining with a recipe that drives worse or whose masks
drift off the road structure fails here. The bounds are the issue's targets or close to them; the
shipped model's values are in the comments, and the model trained without the activation penalty
(shift 0.69 / 0.29, lane markings 1.7, road edges 1.7, sky 0.21 on the same frames) fails two
of the three, and the recipe with DAgger at the penalty before (0.2: sky 0.24) fails the last.
The full evaluation is in pilotnet/weights/.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from pilotnet.logs.reader import open_recording
from pilotnet.model.checkpoint import SHIPPED_MODEL, load_model
from pilotnet.sim.labels import CLASS_NAMES
from pilotnet.training.evaluate import saliency_vs_labels, shift_summary, spread_frames
from pilotnet.training.simdrives import closed_loop

DRIVES = Path(__file__).resolve().parents[2] / "recordings" / "roadworld"

pytestmark = pytest.mark.skipif(
    not SHIPPED_MODEL.exists() or not DRIVES.is_dir(), reason="shipped model or drives missing"
)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return load_model().eval()


@pytest.fixture(scope="module")
def drives():
    return [open_recording(p) for p in sorted(DRIVES.glob("*.mcap"))]


def test_it_drives_unseen_roads_without_an_intervention(model):
    """Closed loop on roads never used in training: never more than 1 m off the lane centre."""
    res = closed_loop(model, km=0.4, seed=1100, road_m=200, progress=False)
    assert res.km == pytest.approx(0.4, abs=0.01) and res.roads >= 2
    assert res.interventions == 0 and res.max_abs_offset_m < 1.0, res


def test_visualbackprop_passes_the_papers_shift_test(model, drives):
    """Shifting VisualBackProp's Class 1 moves the steering like the whole image; Class 2 barely.

    At the sizes this model was accepted with: a 30-frame-pixel dilation and +-40 px shifts of
    the 640-wide frames. The README's trust section has the numbers at the frame-relative
    defaults (96 px, +-128 px)."""
    frames, _ = spread_frames(drives, 12)
    s = shift_summary(
        model, frames, method="visualbackprop", shifts=range(-40, 41, 4), dilation_px=30
    )
    assert s.class1_rel > 0.75 and s.class2_rel < 0.3, s  # shipped: 0.90 / 0.10


def test_visualbackprop_mass_lies_on_lane_markings_and_road_edges(model, drives):
    """Mass share over area share: at least 2 on lane markings and road edges, below 1 on the road
    surface, below 0.2 on the sky (the issue's targets)."""
    frames, labels = spread_frames(drives, 16)
    score = saliency_vs_labels(model, frames, labels, CLASS_NAMES, methods=["visualbackprop"])
    r = score["visualbackprop"].ratio
    assert r["lane_marking"] > 2 and r["road_edge"] > 2 and r["road"] < 1, r  # 12.8, 4.2, 0.35
    assert r["sky"] < 0.2, r  # 0.06
