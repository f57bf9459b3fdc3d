"""The paper's augmentation for real logs: a flat-ground viewpoint transform and its label correction.

PilotNet (Bojarski et al. 2016) trains on views of the road as if the car were off-centre or
off-orientation, labelled with the steering that brings it back. For a real log the shifted view
has to be synthesised from the one camera image; this module does it under the paper's flat-ground
assumption:

Vehicle frame: X right, Y down, Z forward, origin at the camera, ground plane Y = h (camera height
above the road). The camera is pitched down by `pitch`: P_cam = R_p P_veh. A virtual camera moved
right by d and yawed right (clockwise seen from above) by psi sees P_new = R_p R_y (P_veh - t) with
t = (d, 0, 0). A ground point satisfies n.P = h (n = (0, 1, 0)), so P - t = (I - t n^T / h) P and

    H_ground = K R_p R_y (I - t n^T / h) R_p^T K^-1        (old pixel -> new pixel, below the horizon)
    H_far    = K R_p R_y R_p^T K^-1                          (points at infinity: sky, far scenery)

Both agree on the horizon, so the new view is H_ground below the horizon row and H_far above it:
continuous, and exact for everything that really lies on flat ground. Objects standing up (cars,
trees) are smeared, as in the paper.

Label correction (the paper: "the car returns to the lane centre in 2 seconds"): a car displaced
right by d metres with heading error psi (right, radians) follows the cubic path
y(s) = d + psi s + a s^2 + b s^3 with y(L) = 0 and y'(L) = 0 at L = v T (T = 2 s), which gives
y''(0) = -6 d / L^2 - 4 psi / L. So the corrected label is

    kappa = kappa_logged - sign * (6 d / L^2 + 4 psi / L)          (1/m)

where sign = +1 when positive steering turns right, -1 when it turns left. Applied as a controller
this is a damped second-order return (damping ratio 2/sqrt(6) = 0.82, no overshoot to speak of).
Side cameras (the Udacity logs) are the same correction with psi = 0 and d = minus the camera's
lateral offset (a left camera sees the view of a car displaced to the left).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

RETURN_TIME_S = 2.0  # the paper's "returns to the lane centre in 2 seconds"
# Below this speed the 2 s return path is held at 10 m. At walking pace a 2 s return is a
# parking manoeuvre: with a 0.8 m side camera at 2 m/s it asked for 0.3 1/m, past a car's lock
# (about 0.2 1/m), and such frames dominated the loss of the Udacity check.
MIN_SPEED_MPS = 5.0


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera mounted on the car: intrinsics in pixels, height in metres, pitch in radians."""

    width: int  # image columns
    height: int  # image rows
    fx: float  # focal length in pixels (x)
    fy: float  # focal length in pixels (y)
    cx: float  # principal point (x)
    cy: float  # principal point (y)
    mount_height_m: float = 1.4  # camera above the road
    pitch_rad: float = 0.0  # positive looks down

    @classmethod
    def from_fov(
        cls,
        width: int,
        height: int,
        hfov_deg: float,
        mount_height_m: float = 1.4,
        pitch_rad: float = 0.0,
    ) -> CameraModel:
        """A centred camera with square pixels and the given horizontal field of view."""
        f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(width, height, f, f, width / 2, height / 2, mount_height_m, pitch_rad)

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    def horizon_row(self) -> float:
        """Image row of the horizon (ground points at infinity); above the centre when pitched down."""
        return self.cy - self.fy * math.tan(self.pitch_rad)

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera for an image resized to width x height."""
        sx, sy = width / self.width, height / self.height
        return CameraModel(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            self.cx * sx,
            self.cy * sy,
            self.mount_height_m,
            self.pitch_rad,
        )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        names = cls.__dataclass_fields__.keys()
        return cls(**{k: d[k] for k in names if k in d})


def _pitch_matrix(pitch: float) -> np.ndarray:
    """R_p: vehicle -> camera coordinates for a camera pitched down by `pitch`."""
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], np.float64)


def _yaw_matrix(yaw: float) -> np.ndarray:
    """R_y: old vehicle -> new vehicle coordinates for a heading turned right by `yaw`."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]], np.float64)


def viewpoint_homographies(
    camera: CameraModel, shift_m: float, yaw_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """(H_ground, H_far): 3x3 maps from old to new pixels for a camera moved right and yawed right."""
    K = camera.K()
    R_p, R_y = _pitch_matrix(camera.pitch_rad), _yaw_matrix(yaw_rad)
    t = np.array([[shift_m], [0.0], [0.0]])
    n = np.array([[0.0, 1.0, 0.0]])
    K_inv = np.linalg.inv(K)
    h_ground = K @ R_p @ R_y @ (np.eye(3) - t @ n / camera.mount_height_m) @ R_p.T @ K_inv
    h_far = K @ R_p @ R_y @ R_p.T @ K_inv
    return h_ground / h_ground[2, 2], h_far / h_far[2, 2]


def viewpoint_transform(
    image: np.ndarray, camera: CameraModel, shift_m: float, yaw_rad: float
) -> np.ndarray:
    """The view (H, W, C) from a camera moved right by shift_m and yawed right by yaw_rad (flat ground)."""
    h, w = image.shape[:2]
    if (w, h) != (camera.width, camera.height):
        camera = camera.scaled(w, h)
    if shift_m == 0 and yaw_rad == 0:
        return image.copy()
    h_ground, h_far = viewpoint_homographies(camera, shift_m, yaw_rad)
    # Rows strictly below the horizon are ground; the rest are treated as infinitely far away.
    split = int(np.clip(math.floor(camera.horizon_row()) + 1, 0, h))
    out = np.empty_like(image)
    flags = cv2.INTER_LINEAR
    border = cv2.BORDER_REPLICATE  # edge pixels extend into the uncovered corner, as in the paper
    if split > 0:
        out[:split] = _warp_rows(image, h_far, 0, split, flags, border)
    if split < h:
        out[split:] = _warp_rows(image, h_ground, split, h, flags, border)
    return out


def _warp_rows(
    image: np.ndarray, H: np.ndarray, r0: int, r1: int, flags: int, border: int
) -> np.ndarray:
    """Rows r0..r1 of warpPerspective(image, H): only the output rows needed are computed."""
    shift = np.array([[1, 0, 0], [0, 1, -r0], [0, 0, 1]], np.float64)
    w = image.shape[1]
    res = cv2.warpPerspective(image, shift @ H, (w, r1 - r0), flags=flags, borderMode=border)
    return res.reshape((r1 - r0, w) + image.shape[2:])


def corrected_steering(
    steering: float | np.ndarray,
    shift_m: float | np.ndarray,
    yaw_rad: float | np.ndarray,
    speed_mps: float | np.ndarray,
    right_positive: bool = False,
    return_time_s: float = RETURN_TIME_S,
) -> float | np.ndarray:
    """The label (1/m) that brings a car displaced right by shift_m, yawed right by yaw_rad, back in 2 s.

    kappa = steering - sign * (6 d / L^2 + 4 psi / L), L = max(v, 5 m/s) * T; see the module text.
    `right_positive` says which way positive steering turns (False: positive turns left, as in ROS).
    """
    L = np.maximum(np.asarray(speed_mps, np.float64), MIN_SPEED_MPS) * return_time_s
    correction_right = -(6.0 * np.asarray(shift_m) / L**2 + 4.0 * np.asarray(yaw_rad) / L)
    sign = 1.0 if right_positive else -1.0
    out = np.asarray(steering, np.float64) + sign * correction_right
    return float(out) if out.ndim == 0 else out


def side_camera_steering(
    steering: float | np.ndarray,
    camera_offset_m: float,
    speed_mps: float | np.ndarray,
    right_positive: bool = False,
) -> float | np.ndarray:
    """Label for a side camera mounted camera_offset_m to the right (negative: left) of the centre one.

    The side camera's image is what the centre camera would see with the car displaced by that
    offset, so it gets the same correction with zero yaw.
    """
    return corrected_steering(steering, camera_offset_m, 0.0, speed_mps, right_positive)


@dataclass(frozen=True)
class AugmentRange:
    """Ranges of the random viewpoint changes (uniform in +-max), as in the paper's shifts and rotations."""

    max_shift_m: float = 1.0  # lateral displacement of the virtual camera
    max_yaw_rad: float = math.radians(6.0)  # heading error of the virtual camera

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """n (shift_m, yaw_rad) pairs drawn uniformly."""
        shifts = rng.uniform(-self.max_shift_m, self.max_shift_m, n)
        yaws = rng.uniform(-self.max_yaw_rad, self.max_yaw_rad, n)
        return shifts, yaws
