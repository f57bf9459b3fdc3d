"""Flat-ground camera geometry of the explorer, checked against the simulator's own camera model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.geometry import GroundCamera, arc_points
from pilotnet.sim.camera import Camera


def sim_camera() -> tuple[Camera, GroundCamera]:
    cam = Camera(width=640, height=360, hfov_deg=60.0, mount_height_m=1.4, pitch_deg=4.0)
    return cam, GroundCamera.from_calibration(cam.calibration(), 640, 360)


def test_projection_matches_the_simulators_camera():
    """Ground points land on the same pixels as pilotnet.sim.camera.Camera.project (independent code)."""
    cam, ground = sim_camera()
    pts = np.array([[5.0, 0.0], [10.0, 2.0], [25.0, -3.5], [60.0, 1.0]])
    expected, depth = cam.project(np.concatenate([pts, np.zeros((4, 1))], axis=1))
    assert (depth > 0).all()
    np.testing.assert_allclose(ground.project(pts), expected, atol=1e-9)
    assert not ground.assumed, "a calibration with the mounting is not an assumption"


def test_unproject_inverts_project_and_rejects_the_sky():
    """Pixels below the horizon go back to the ground point they came from; above it, NaN."""
    _, ground = sim_camera()
    pts = np.array([[4.0, 1.0], [12.0, -2.0], [40.0, 5.0]])
    np.testing.assert_allclose(ground.unproject(ground.project(pts)), pts, atol=1e-6)
    sky = ground.unproject(np.array([[320.0, 10.0]]))
    assert np.isnan(sky).all()


def test_calibration_is_scaled_to_the_frame_size():
    """Intrinsics measured at 640x360 scale with the frame: the same ground point, twice the pixels."""
    cam, small = sim_camera()
    big = GroundCamera.from_calibration(cam.calibration(), 1280, 720)
    p = np.array([[15.0, 1.5]])
    np.testing.assert_allclose(big.project(p), 2 * small.project(p), atol=1e-9)


def test_missing_or_broken_calibration_gives_the_assumed_default_camera():
    for cal in (None, {}, {"fx": "x"}, {"K": [1, 2]}):
        cam = GroundCamera.from_calibration(cal, 960, 540)
        assert cam.assumed and cam.width == 960
        # 60 degree horizontal field of view: fx = 480 / tan(30 deg).
        assert cam.fx == pytest.approx(480 / math.tan(math.radians(30)))


@pytest.mark.parametrize("k", [0.02, -0.05, 0.1])
def test_arc_points_lie_on_the_turning_circle_and_positive_turns_left(k):
    """Points of a constant-curvature path are at distance r = 1/|k| from the circle's centre."""
    pts = arc_points(k, length_m=20.0, n=30, start_m=0.0)
    centre = np.array([0.0, 1.0 / k])  # the centre lies to the left for k > 0
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), 1 / abs(k), rtol=1e-9)
    assert np.sign(pts[-1, 1]) == np.sign(k), "positive 1/r (left, as the logs store it) goes to +y"
    # Arc length: 20 m along the circle from the car.
    assert abs(k) * 20.0 == pytest.approx(2 * math.asin(np.linalg.norm(pts[-1]) * abs(k) / 2))


def test_zero_curvature_is_straight_ahead():
    pts = arc_points(0.0, length_m=10.0, n=5, start_m=2.0)
    np.testing.assert_array_equal(pts[:, 1], 0.0)
    np.testing.assert_allclose(pts[:, 0], [2, 4, 6, 8, 10])


def test_a_logs_camera_mount_wins_over_bare_intrinsics():
    """The road world stores intrinsics + mounting in `camera_mount`: the 3D view uses those."""
    import json
    from types import SimpleNamespace

    cam = Camera(width=640, height=360, hfov_deg=60.0, mount_height_m=1.4, pitch_deg=4.0)
    bare = {"width": 640, "height": 360, "K": [cam.fx, 0, 320, 0, cam.fy, 180, 0, 0, 1]}
    rec = SimpleNamespace(
        metadata={
            "pilotnet": {
                "calibration": json.dumps(bare),
                "camera_mount": json.dumps(cam.calibration()),
            }
        },
        calibration=None,
    )
    g = GroundCamera.from_recording(rec, 640, 360)
    assert not g.assumed and g.height_m == 1.4 and g.pitch_rad == pytest.approx(cam.pitch_rad)
    only_k = SimpleNamespace(
        metadata={"pilotnet": {"calibration": json.dumps(bare)}}, calibration=None
    )
    g2 = GroundCamera.from_recording(only_k, 640, 360)
    assert g2.assumed and g2.fx == pytest.approx(cam.fx), "intrinsics kept, mounting assumed"
