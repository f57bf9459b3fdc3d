"""Road-world samples and closed loop: labels from the true pose, exact arcs, interventions by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("pilotnet.sim.render")

from app_helpers import Constant  # noqa: E402

from pilotnet.model.roi import Roi  # noqa: E402
from pilotnet.sim.camera import Camera  # noqa: E402
from pilotnet.sim.road import Centreline  # noqa: E402
from pilotnet.sim.world import Lighting, RoadStyle, World  # noqa: E402
from pilotnet.training.simdrives import (  # noqa: E402
    START_S,
    drive_world,
    lane_label,
    sample_positions,
    world_samples,
)

SMALL = Camera(width=96, height=54)


def flat_world(curvature: float = 0.0, length: float = 400.0, speed: float = 10.0) -> World:
    """A plain road of constant curvature, nothing beside it."""
    ds = 0.25
    cl = Centreline.from_curvature(np.full(int(length / ds) + 1, curvature), ds)
    return World(cl, RoadStyle(), Lighting(), speed_mps=speed)


def test_lane_label_signs_and_size():
    """Left of centre -> steer right (negative); on a left curve at the centre -> the road's curvature."""
    assert lane_label(0.0, 0.5, 0.0, 10.0) == pytest.approx(-6 * 0.5 / 20.0**2)
    assert lane_label(0.0, 0.0, 0.05, 10.0) == pytest.approx(-4 * 0.05 / 20.0)
    assert lane_label(0.01, 0.0, 0.0, 10.0) == pytest.approx(0.01)


def test_straight_road_no_steering_no_interventions():
    """Steering 0 on a straight road: the car stays on the centre line; autonomy would be 100%."""
    log = drive_world(Constant(0.0), flat_world(), SMALL, SMALL.default_roi(), 100.0)
    assert log.interventions == 0
    assert max(abs(d) for d in log.offsets) < 1e-6
    assert log.distance_m == pytest.approx(100.0, abs=1.0)
    assert log.elapsed_s == pytest.approx(10.0, abs=0.1)


def test_constant_turn_on_a_straight_road_intervenes_every_sqrt_2_over_kappa_metres():
    """Steering 1/20 m: 1 m off centre after about sqrt(2 * 1 m * 20 m) = 6.3 m, then reset, and again."""
    kappa = 0.05
    log = drive_world(Constant(kappa), flat_world(), SMALL, SMALL.default_roi(), 126.0, fps=100.0)
    # 1 m off after an arc of 20 * acos(1 - 1/20) = 6.35 m; frames (checks) come every 0.1 m, so
    # the check after 64 frames (6.4 m) is the first one past 1 m.
    step = flat_world().speed_mps / 100.0
    per = math.ceil(20 * math.acos(1 - 1 / 20) / step) * step
    assert log.interventions == math.floor(log.distance_m / per + 1e-9) == 19


def test_world_samples_labels_come_from_the_rendered_pose():
    """Each shifted view is the rendering from the pose its label implies (d = -label * L^2 / 6 on a
    straight road with no wander and no yaw), and the recorded view on the centre has label 0."""
    from pilotnet.model.preprocess import to_network_input
    from pilotnet.sim.render import Renderer
    from pilotnet.training.augment import AugmentRange
    from pilotnet.training.simdrives import Wander

    w = flat_world()
    roi = SMALL.default_roi()
    s = world_samples(
        w, SMALL, roi, seed=1, max_frames=3, shifted_views=2, augment=AugmentRange(1.0, 0.0),
        wander=Wander(0.0), jpeg_quality=None, noise=False,
    )  # fmt: skip
    assert len(s) == 9 and s.views.tolist() == [0, 1, 1] * 3
    assert s.inputs.dtype == torch.uint8 and s.inputs.shape[1:] == (3, 66, 200)
    L = 2 * w.speed_mps
    r = Renderer(w, SMALL, noise=False)
    for k, s_k in enumerate(sample_positions(w, 10.0, 3)):
        assert s.labels[3 * k].item() == pytest.approx(0.0, abs=1e-9)
        for j in (1, 2):
            d = -s.labels[3 * k + j].item() * L**2 / 6
            assert 0 < abs(d) <= 1.0
            t = (s_k - START_S) / w.speed_mps
            img = r.render(w.pose(s_k, d, 0.0), s_k, t, labels=False).image
            want = to_network_input(img, roi)[0]
            assert (s.inputs[3 * k + j].float() - want).abs().max() <= 1.0
    # Distinct views really differ (a shift moves the road in the image).
    assert (s.inputs[1].float() - s.inputs[0].float()).abs().mean() > 1.0


def test_capped_samples_are_spread_over_the_whole_drive():
    """max_frames picks frames across the road, not its (straight) start: first at the start,
    last at the end, 10 fps spacing multiples in between."""
    w = flat_world()
    every = sample_positions(w, 10.0)
    picked = sample_positions(w, 10.0, 5)
    assert len(picked) == 5 and picked[0] == every[0] and picked[-1] == every[-1]
    assert np.all(np.isin(picked, every))
    assert len(sample_positions(w, 10.0, 10**6)) == len(every)


def _jpeg_round_trip(img: np.ndarray, quality: int = 90) -> np.ndarray:
    """The whole frame through JPEG, as a recording stores it (the reference)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR))[..., ::-1]


@pytest.mark.parametrize(
    "roi",
    [
        Camera().default_roi(),
        Roi(left=0.0, top=0.0, width=1.0, height=0.4),  # the frame's first row
        Roi(left=0.1, top=0.5123, width=0.8, height=0.4877),  # to the last row
        Roi(left=0.0, top=0.21, width=1.0, height=0.33),
    ],
)
def test_a_jpeg_band_gives_the_roi_of_the_whole_frames_round_trip_bit_for_bit(roi):
    """`jpeg_roi` codes only the rows the ROI depends on; its ROI pixels are those of the whole
    frame's round trip, on rendered frames and on noise (where every block's chroma differs)."""
    from pilotnet.sim.render import Renderer
    from pilotnet.sim.scenarios import make_world
    from pilotnet.training.simdrives import jpeg_roi, jpeg_rows

    cam = Camera(width=640, height=360)
    w = make_world("marked-lanes-cars-crosswalk", 4, 300.0)
    r = Renderer(w, cam)
    frames = [r.render(w.pose(s, 0.4, 0.03), s, labels=False).image for s in (40.0, 120.0, 200.0)]
    frames.append(np.random.default_rng(0).integers(0, 256, (360, 640, 3), dtype=np.uint8))
    x0, y0, x1, y1 = roi.pixels(640, 360)
    top, bottom = jpeg_rows(360, 640, roi)
    assert top % 16 == 0 and top <= y0 and y1 <= bottom <= 360
    if roi == Camera().default_roi():
        assert (top, bottom) == (112, 352)  # 240 of the 360 rows coded
    for img in frames:
        whole = _jpeg_round_trip(img)
        band = jpeg_roi(img, 90, roi)
        assert np.array_equal(band[y0:y1, x0:x1], whole[y0:y1, x0:x1])
        assert np.array_equal(band[:top], img[:top]) and np.array_equal(band[bottom:], img[bottom:])
    assert jpeg_roi(frames[0], None, roi) is frames[0]


def test_a_jpeg_band_without_the_upsampling_margin_would_differ():
    """The margin of one chroma row is needed: a band cut at the ROI's own 16-row block edge
    changes its first rows (so the exactness test above can fail)."""
    img = np.random.default_rng(1).integers(0, 256, (360, 640, 3), dtype=np.uint8)
    whole = _jpeg_round_trip(img)
    cut = _jpeg_round_trip(np.ascontiguousarray(img[128:336]))
    assert not np.array_equal(cut, whole[128:336])
