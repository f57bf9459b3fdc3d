"""Viewpoint transform and label correction against a ray-cast flat-ground renderer and hand algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilotnet.training.augment import (
    AugmentRange,
    CameraModel,
    corrected_steering,
    side_camera_steering,
    viewpoint_homographies,
    viewpoint_transform,
)

CAM = CameraModel.from_fov(160, 90, hfov_deg=70, mount_height_m=1.5, pitch_rad=math.radians(8))


def camera_rays(cam: CameraModel, shift_m: float, yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel: the ray direction in the *original* vehicle frame, and the camera centre there.

    Built from first principles (look direction, right and down axes of a yawed, pitched camera),
    not from the module's matrices.
    """
    v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64) + 0.0
    xn, yn = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy  # normalised image coordinates
    p, y = cam.pitch_rad, yaw_rad
    forward = np.array([math.sin(y) * math.cos(p), math.sin(p), math.cos(y) * math.cos(p)])
    right = np.array([math.cos(y), 0.0, -math.sin(y)])
    down = np.cross(forward, right)  # Y down, X right, Z forward is right-handed: down = f x r
    rays = forward + xn[..., None] * right + yn[..., None] * down  # (H, W, 3)
    return rays, np.array([shift_m, 0.0, 0.0])


def render_ground(cam: CameraModel, shift_m: float = 0.0, yaw_rad: float = 0.0) -> np.ndarray:
    """Ray-cast a textured flat ground (1 m checkerboard + lane lines) and a sky gradient."""
    rays, origin = camera_rays(cam, shift_m, yaw_rad)
    hits = rays[..., 1] > 1e-9  # rays pointing below the horizon meet the ground
    t = np.where(hits, cam.mount_height_m / np.maximum(rays[..., 1], 1e-9), 0.0)
    X = origin[0] + t * rays[..., 0]
    Z = origin[2] + t * rays[..., 2]
    ground = hits & (Z < 400)
    chk = ((np.floor(X) + np.floor(Z / 2)) % 2).astype(np.float64)
    img = np.zeros((cam.height, cam.width, 3), np.float64)
    img[..., 0] = np.where(ground, 70 + 90 * chk + 60 * (np.abs(np.abs(X) - 1.8) < 0.15), 0)
    img[..., 1] = np.where(ground, 80 + 40 * np.sin(X * 1.3) ** 2, 0)
    img[..., 2] = np.where(ground, 90 + 30 * np.cos(Z * 0.4) ** 2, 0)
    sky = ~ground
    img[sky] = [150, 180, 220]
    return img.clip(0, 255).astype(np.uint8)


@pytest.mark.parametrize("shift_m,yaw_deg", [(0.6, 0.0), (-0.8, 0.0), (0.0, 4.0), (0.5, -3.0)])
def test_homography_maps_ground_points_like_a_moved_camera(shift_m, yaw_deg):
    """Ground points projected by the original camera map by H_ground to their projection in the new one."""
    yaw = math.radians(yaw_deg)
    h_ground, _ = viewpoint_homographies(CAM, shift_m, yaw)
    rng = np.random.default_rng(0)
    pts = np.stack(
        [rng.uniform(-5, 5, 50), np.full(50, CAM.mount_height_m), rng.uniform(6, 60, 50)], 1
    )

    def project(P, origin, yaw_):
        f = np.array(
            [
                math.sin(yaw_) * math.cos(CAM.pitch_rad),
                math.sin(CAM.pitch_rad),
                math.cos(yaw_) * math.cos(CAM.pitch_rad),
            ]
        )
        r = np.array([math.cos(yaw_), 0, -math.sin(yaw_)])
        d = np.cross(f, r)
        q = P - origin
        zc, xc, yc = q @ f, q @ r, q @ d
        return np.stack([CAM.cx + CAM.fx * xc / zc, CAM.cy + CAM.fy * yc / zc], 1)

    old = project(pts, np.zeros(3), 0.0)
    new = project(pts, np.array([shift_m, 0, 0]), yaw)
    hom = np.c_[old, np.ones(len(old))] @ h_ground.T
    np.testing.assert_allclose(hom[:, :2] / hom[:, 2:], new, atol=1e-6)


@pytest.mark.parametrize("shift_m,yaw_deg", [(0.7, 0.0), (0.0, -5.0), (-0.5, 3.0)])
def test_transformed_view_matches_the_view_rendered_from_the_moved_camera(shift_m, yaw_deg):
    """Warping the centre view equals ray-casting from the shifted, yawed camera (interior pixels)."""
    yaw = math.radians(yaw_deg)
    warped = viewpoint_transform(render_ground(CAM), CAM, shift_m, yaw).astype(np.float64)
    truth = render_ground(CAM, shift_m, yaw).astype(np.float64)
    horizon = int(CAM.horizon_row())
    # Rows well below the horizon and away from the side borders (which are filled by replication).
    rows = slice(horizon + 12, CAM.height)
    cols = slice(20, CAM.width - 20)
    err = np.abs(warped[rows, cols] - truth[rows, cols])
    assert np.median(err) < 2.0  # bilinear resampling vs exact ray casting
    assert np.mean(err > 40) < 0.03  # only checker edges may differ by a pixel
    # Sky stays sky: far scenery only turns with the camera.
    assert np.all(warped[: horizon - 2, cols] == [150, 180, 220])


def test_identity_and_scaled_camera():
    """No shift and no yaw returns the image unchanged; a half-size image uses the scaled camera."""
    img = render_ground(CAM)
    assert np.array_equal(viewpoint_transform(img, CAM, 0.0, 0.0), img)
    big = CameraModel.from_fov(320, 180, 70, 1.5, math.radians(8))
    small = viewpoint_transform(render_ground(big), big, 0.5, 0.0)
    assert small.shape == (180, 320, 3)
    assert big.scaled(160, 90) == CAM


def test_pure_yaw_moves_the_far_scene_by_f_tan_yaw():
    """With no pitch, a yaw right by psi moves the image centre's content left by fx * tan(psi)."""
    cam = CameraModel.from_fov(200, 100, 60, 1.5, 0.0)
    _, h_far = viewpoint_homographies(cam, 0.0, math.radians(5))
    p = h_far @ np.array([cam.cx, cam.cy, 1.0])
    assert p[0] / p[2] == pytest.approx(cam.cx - cam.fx * math.tan(math.radians(5)))
    assert p[1] / p[2] == pytest.approx(cam.cy)


def test_correction_is_the_cubic_that_returns_in_two_seconds():
    """The correction equals y''(0) of the cubic with y(0)=d, y'(0)=psi, y(L)=y'(L)=0, solved numerically."""
    d, psi, v = 0.7, 0.04, 12.0
    L = 2.0 * v
    # y = c0 + c1 s + c2 s^2 + c3 s^3
    A = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [1, L, L**2, L**3], [0, 1, 2 * L, 3 * L**2]], float)
    c = np.linalg.solve(A, [d, psi, 0, 0])
    curvature_right = 2 * c[2]
    assert corrected_steering(0.01, d, psi, v, right_positive=True) == pytest.approx(
        0.01 + curvature_right
    )
    assert corrected_steering(0.01, d, psi, v, right_positive=False) == pytest.approx(
        0.01 - curvature_right
    )


def test_corrected_controller_brings_the_car_back():
    """Steering a kinematic car by the corrected label follows the damped return d'' + 4/L d' + 6/L² d = 0.

    Reference: the closed form e^(-2s/L) (cos(√2 s/L) + √2 sin(√2 s/L)) for a 1 m start offset.
    """
    v, dt = 10.0, 0.01
    L = 2.0 * v
    y, heading = 1.0, 0.0  # metres right of the centre line, radians right
    offsets = []
    for _ in range(int(4.0 / dt)):
        kappa_right = corrected_steering(0.0, y, heading, v, right_positive=True)
        heading += v * kappa_right * dt
        y += v * math.sin(heading) * dt
        offsets.append(y)
    s = v * dt * np.arange(1, len(offsets) + 1)
    ref = np.exp(-2 * s / L) * (
        np.cos(math.sqrt(2) * s / L) + math.sqrt(2) * np.sin(math.sqrt(2) * s / L)
    )
    np.testing.assert_allclose(offsets, ref, atol=0.02)
    assert abs(offsets[int(2.0 / dt)]) < 0.25 and abs(offsets[-1]) < 0.03
    assert min(offsets) > -0.05  # hardly any overshoot (damping ratio 0.82)


def test_side_cameras_and_sign_conventions():
    """A left camera (offset -0.8 m) sees a car displaced left: its label turns more right."""
    left = side_camera_steering(0.0, -0.8, 15.0, right_positive=True)
    right = side_camera_steering(0.0, 0.8, 15.0, right_positive=True)
    assert left > 0 > right and left == pytest.approx(-right)
    assert left == pytest.approx(6 * 0.8 / 30.0**2)
    # Slow logs: the return path is held at 2 s x 5 m/s, so a 1 m shift asks for 6 / 10^2 1/m
    # at most, well inside a car's lock (about 0.2 1/m).
    assert corrected_steering(0.0, 1.0, 0.0, 0.0) == corrected_steering(0.0, 1.0, 0.0, 5.0)
    assert abs(corrected_steering(0.0, 1.0, 0.0, 0.5)) == pytest.approx(0.06)
    arr = corrected_steering(np.zeros(3), np.array([0.0, 1.0, -1.0]), 0.0, 10.0)
    assert arr.shape == (3,) and arr[0] == 0 and arr[1] == -arr[2]


def test_augment_range_is_uniform_within_bounds():
    """Drawn shifts and yaws stay inside +-max and cover both signs."""
    s, y = AugmentRange(0.5, 0.1).sample(np.random.default_rng(0), 1000)
    assert np.abs(s).max() <= 0.5 and np.abs(y).max() <= 0.1
    assert s.min() < -0.45 and s.max() > 0.45
