"""The 3D view's ground image: the camera frame warped onto the road through the calibration."""

from __future__ import annotations

import numpy as np

from app.geometry import GroundCamera
from app.scene import AHEAD_M, PX_PER_M, SIDE_M, _box_edges, birds_eye
from pilotnet.sim.camera import Camera


def test_ground_image_samples_the_pixel_each_road_point_projects_to():
    """Encode each camera pixel's coordinates in its value; the bird's-eye pixel of ground point
    (x, y) must hold the coordinates the simulator's camera projects (x, y, 0) to."""
    cam = Camera(width=640, height=360, hfov_deg=60.0, mount_height_m=1.4, pitch_deg=4.0)
    g = GroundCamera.from_calibration(cam.calibration(), 640, 360)
    v, u = np.mgrid[0:360, 0:640].astype(np.float32)
    bev_u, bev_v = birds_eye(u, g), birds_eye(v, g)
    for x, y in [(10.0, 0.0), (20.0, 3.0), (35.0, -4.0)]:
        r = int((AHEAD_M[1] - x) * PX_PER_M)  # rows run far to near
        c = int((SIDE_M - y) * PX_PER_M)  # columns run left to right
        xc = AHEAD_M[1] - (r + 0.5) / PX_PER_M
        yc = SIDE_M - (c + 0.5) / PX_PER_M
        uv, _ = cam.project(np.array([[xc, yc, 0.0]]))
        pu, pv = uv[0]
        # cv2.remap interpolates in fixed point, 1/32 pixel steps.
        assert abs(bev_u[r, c] - pu) < 0.05
        assert abs(bev_v[r, c] - pv) < 0.05


def test_road_outside_the_camera_view_is_masked_out():
    g = GroundCamera.default(640, 360)
    mask = birds_eye(np.ones((360, 640), np.float32), g)
    assert mask.max() == 1.0 and mask.min() == 0.0, "beyond the image edges the mask is 0"
    near_corner = mask[-1, 0]  # 3 m ahead, 12 m to the left: outside a 60 degree view
    assert near_corner == 0.0


def test_car_outline_has_the_twelve_edges_of_a_box():
    e = _box_edges((0, 0, 0), (4, 2, 1))
    assert e.shape == (12, 2, 3)
    lengths = sorted(np.linalg.norm(e[:, 1] - e[:, 0], axis=1).round(6))
    assert lengths == [1.0] * 4 + [2.0] * 4 + [4.0] * 4


def test_the_3d_views_note_is_in_short_lines_that_fit_a_narrow_view():
    """Between the monitor and the controls the 3D view can be about 120 px wide (1280x800): the
    note is cut into lines of at most NOTE_MAX_CHARS, about 110 px in the label's font."""
    from app.scene import NOTE_MAX_CHARS, camera_note

    for assumed in (True, False):
        lines = camera_note(assumed).split("\n")
        assert len(lines) >= 2 and all(0 < len(line) <= NOTE_MAX_CHARS for line in lines)
    assert "assumed" in camera_note(True) and "calibration" in camera_note(False)
