"""The road world's camera: a pinhole on the car's roof, pitched down, and its flat-ground geometry.

Vehicle frame: X forward, Y left, Z up, origin on the ground below the camera (the point whose
lateral offset from the lane centre is measured). The camera sits at (0, 0, mount_height_m) and
looks along X, tilted down by `pitch_deg`. Image convention as OpenCV: u right, v down, pixel
(u, v) centred on integer coordinates, K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with the principal
point at (width / 2, height / 2), the same as `pilotnet.augment.CameraModel.from_fov`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from pilotnet.model.preprocess import INPUT_HEIGHT, INPUT_WIDTH, Roi


@dataclass(frozen=True)
class Camera:
    """Resolution, field of view and mounting of the front camera; the defaults are the sim's."""

    width: int = 640  # pixels; 16:9 like most dash cameras
    height: int = 360
    hfov_deg: float = 60.0  # horizontal field of view
    mount_height_m: float = 1.4  # above the road, a saloon's roof line
    pitch_deg: float = 4.0  # looks down: horizon about 39% from the top at the defaults

    @property
    def fx(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def fy(self) -> float:
        return self.fx  # square pixels

    @property
    def cx(self) -> float:
        return self.width / 2

    @property
    def cy(self) -> float:
        return self.height / 2

    @property
    def pitch_rad(self) -> float:
        return math.radians(self.pitch_deg)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    def horizon_row(self) -> float:
        """Image row (may be fractional) where ground points at infinity appear."""
        return self.cy - self.fy * math.tan(self.pitch_rad)

    def _axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera right, down and forward axes in vehicle coordinates."""
        c, s = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        right = np.array([0.0, -1.0, 0.0])
        down = np.array([-s, 0.0, -c])
        forward = np.array([c, 0.0, -s])
        return right, down, forward

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) vehicle-frame points -> (N, 3) camera coordinates (x right, y down, z forward)."""
        right, down, forward = self._axes()
        p = np.asarray(points, np.float64) - np.array([0.0, 0.0, self.mount_height_m])
        return np.stack([p @ right, p @ down, p @ forward], axis=-1)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) vehicle-frame points -> ((N, 2) pixel coordinates, (N,) depth along the optical axis).

        Points behind the camera get a non-positive depth and meaningless pixels; callers clip.
        """
        pc = self.to_camera(points)
        z = pc[:, 2]
        safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
        uv = np.stack(
            [self.cx + self.fx * pc[:, 0] / safe, self.cy + self.fy * pc[:, 1] / safe], -1
        )
        return uv, z

    def ground_points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where each pixel's ray meets the ground: (X, Y) forward/left in metres and depth, (H, W) each.

        Pixels at or above the horizon get NaN.
        """
        right, down, forward = self._axes()
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        a = (u - self.cx) / self.fx
        b = (v - self.cy) / self.fy
        ray = a[..., None] * right + b[..., None] * down + forward  # (H, W, 3), z_cam = 1
        dz = ray[..., 2]  # vertical component: negative below the horizon
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(dz < 0, self.mount_height_m / -dz, np.nan)  # ray length per unit z_cam
        return ray[..., 0] * t, ray[..., 1] * t, t

    def default_roi(self) -> Roi:
        """The full width, PilotNet's 200:66 aspect, starting a few degrees above the horizon.

        A little sky and the tops of cars ahead stay in view; the car's own bonnet is not rendered.
        For the default camera: Roi(left=0, top=0.3523, width=1, height=0.5867).
        """
        h = min(1.0, self.width * INPUT_HEIGHT / INPUT_WIDTH / self.height)
        above = 0.04 * self.height * (self.hfov_deg / 60.0) ** -1  # ~14 px at the defaults
        top = max(0.0, min(1.0 - h, (self.horizon_row() - above) / self.height))
        return Roi(0.0, round(top, 4), 1.0, round(h, 4))

    def calibration(self) -> dict:
        """Intrinsics and mounting as a recording's metadata stores them."""
        return {
            "width": self.width,
            "height": self.height,
            "K": [float(x) for x in self.K.ravel()],
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "hfov_deg": self.hfov_deg,
            "mount_height_m": self.mount_height_m,
            "pitch_deg": self.pitch_deg,
            "pitch_rad": self.pitch_rad,  # positive looks down
            "distortion": "none (ideal pinhole)",
            "frame": "vehicle X forward, Y left, Z up; camera at (0, 0, mount_height_m)",
        }

    def to_dict(self) -> dict:
        return asdict(self)
