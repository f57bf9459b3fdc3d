"""The sim camera: its ground rays, projection, horizon, intrinsics and default ROI agree."""

import math

import numpy as np

from pilotnet.sim.camera import Camera


def test_ground_points_project_back_onto_their_pixels():
    """Intersecting a pixel's ray with the ground and projecting the hit gives the pixel back."""
    cam = Camera(width=160, height=90)
    X, Y, _ = cam.ground_points()
    v, u = np.nonzero(np.isfinite(X))
    pts = np.stack([X[v, u], Y[v, u], np.zeros(len(u))], -1)
    uv, depth = cam.project(pts)
    assert (depth > 0).all()
    np.testing.assert_allclose(uv[:, 0], u, atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], v, atol=1e-6)


def test_pixels_above_the_horizon_never_meet_the_ground():
    cam = Camera()
    X, _, _ = cam.ground_points()
    hr = cam.horizon_row()
    rows = np.arange(cam.height)
    assert np.isnan(X[rows <= hr]).all()
    assert np.isfinite(X[rows > hr + 1e-9]).all()


def test_horizon_row_matches_the_pitch_by_hand():
    """Default: 640 px wide, 60 deg -> fx = 320 / tan 30 deg = 554.26; 4 deg down -> 180 - fx tan 4."""
    cam = Camera()
    fx = 320 / math.tan(math.radians(30))
    assert abs(cam.fx - fx) < 1e-9
    assert abs(cam.horizon_row() - (180 - fx * math.tan(math.radians(4)))) < 1e-9
    far, _ = cam.project(np.array([[1e7, 0.0, 0.0]]))
    assert abs(far[0, 1] - cam.horizon_row()) < 1e-3


def test_field_of_view_reaches_the_image_edges():
    """A point 30 deg left at camera height lands on column 0 for the default 60 deg camera."""
    cam = Camera(pitch_deg=0.0)
    x = 50.0
    uv, _ = cam.project(np.array([[x, x * math.tan(math.radians(30)), cam.mount_height_m]]))
    assert abs(uv[0, 0] - 0.0) < 1e-9
    assert abs(uv[0, 1] - cam.cy) < 1e-9


def test_default_roi_has_pilotnets_aspect_and_starts_above_the_horizon():
    cam = Camera()
    roi = cam.default_roi()
    x0, y0, x1, y1 = roi.pixels(cam.width, cam.height)
    assert abs((x1 - x0) / (y1 - y0) - 200 / 66) < 0.02
    assert y0 < cam.horizon_row() < y0 + 30  # a little sky and the tops of cars ahead
    assert y1 <= cam.height


def test_calibration_carries_intrinsics_and_mounting():
    c = Camera().calibration()
    K = np.array(c["K"]).reshape(3, 3)
    assert K[0, 0] == c["fx"] and K[0, 2] == 320 and K[1, 2] == 180
    assert c["mount_height_m"] == 1.4 and c["pitch_deg"] == 4.0
