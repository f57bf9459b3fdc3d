"""Flat-ground camera geometry: where a path on the road appears in the image, and back.

The vehicle frame has x forward, y to the left, z up, origin on the ground below the camera (as in
pilotnet/sim/camera.py). A pinhole camera sits at height `height_m`, pitched down by `pitch_rad`.
A log may carry its calibration (the "pilotnet" metadata's `camera_mount`: intrinsics plus
mount_height_m and pitch_deg; or intrinsics only, in `calibration` or a CameraCalibration topic); otherwise a
typical dash camera is assumed (60 degree horizontal field of view, 1.5 m high, level) and the GUI
says so.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

# Steering in this project is the inverse turning radius 1/r in 1/m; positive turns left (the
# convention of pilotnet.logs.vehicle and of the drive logs written by pilotnet.logs.writer).
RIGHT_IS_POSITIVE = False


@dataclass(frozen=True)
class GroundCamera:
    """A pinhole camera over flat ground (intrinsics in pixels of the camera frame)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    height_m: float = 1.5
    pitch_rad: float = 0.0  # positive looks down
    assumed: bool = True  # True when no calibration came with the log

    @classmethod
    def default(cls, width: int, height: int, hfov_deg: float = 60.0) -> GroundCamera:
        f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        # Horizon a little above the middle, as in most dash cameras mounted level.
        return cls(width, height, f, f, width / 2, height * 0.5, assumed=True)

    @classmethod
    def from_calibration(cls, cal: dict | None, width: int, height: int) -> GroundCamera:
        """A camera from a calibration dict (fx, fy, cx, cy or K; mount_height_m, pitch_deg; the
        size it was measured at), scaled to this frame size; the default camera without one."""
        if not isinstance(cal, dict):
            return cls.default(width, height)
        try:
            if "fx" in cal:
                fx, fy, cx, cy = cal["fx"], cal["fy"], cal["cx"], cal["cy"]
            else:
                k = cal["K"]  # neither: a KeyError, and the default camera
                fx, fy, cx, cy = k[0], k[4], k[2], k[5]
            sx = width / float(cal.get("width") or width)
            sy = height / float(cal.get("height") or height)
            return cls(
                width,
                height,
                float(fx) * sx,
                float(fy) * sy,
                float(cx) * sx,
                float(cy) * sy,
                float(cal.get("mount_height_m", 1.5)),
                math.radians(float(cal.get("pitch_deg", 0.0))),
                assumed="mount_height_m" not in cal,  # intrinsics alone leave the mounting a guess
            )
        except (KeyError, IndexError, TypeError, ValueError, ZeroDivisionError):
            return cls.default(width, height)

    @classmethod
    def from_recording(cls, rec, width: int, height: int) -> GroundCamera:
        """The calibration a `pilotnet.recordings.Recording` carries (metadata, then topic)."""
        meta = getattr(rec, "metadata", {}) or {}
        record = meta.get("pilotnet", {}) if isinstance(meta, dict) else {}
        # "camera_mount" (the road world's: intrinsics plus height and pitch) says more than
        # "calibration" (intrinsics only, as foxglove.CameraCalibration has them).
        for key in ("camera_mount", "calibration"):
            text = record.get(key)
            if not text:
                continue
            try:
                return cls.from_calibration(json.loads(text), width, height)
            except ValueError:
                continue
        try:
            cal = rec.calibration
        except Exception:  # a foreign calibration message must not stop the monitor
            cal = None
        if cal is not None:
            return cls.from_calibration(cal.to_dict(), width, height)
        return cls.default(width, height)

    def project(self, ground_xy: np.ndarray) -> np.ndarray:
        """(N, 2) ground points (x forward, y left, metres) -> (N, 2) pixels; NaN behind the camera."""
        x, y = ground_xy[:, 0], ground_xy[:, 1]
        z = -self.height_m * np.ones_like(x)  # points lie on the ground, below the camera
        c, s = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        # Camera axes: forward (depth), right, down; pitched down by pitch_rad around the y axis.
        depth = c * x - s * z
        down = -(s * x + c * z)
        right = -y
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.cx + self.fx * right / depth
            v = self.cy + self.fy * down / depth
        bad = depth <= 0.1
        u[bad], v[bad] = np.nan, np.nan
        return np.stack([u, v], axis=1)

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) pixels -> (N, 2) ground points; NaN for pixels at or above the horizon."""
        u, v = uv[:, 0].astype(np.float64), uv[:, 1].astype(np.float64)
        right = (u - self.cx) / self.fx
        down = (v - self.cy) / self.fy
        c, s = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        # Ray direction in the vehicle frame for camera direction (1, right, down).
        dx = c * 1.0 - s * down
        dz = -(s * 1.0 + c * down)
        dy = -right
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -self.height_m / dz  # ray hits z = -height (the ground) at parameter t
        ok = dz < -1e-6
        x = np.where(ok, t * dx, np.nan)
        y = np.where(ok, t * dy, np.nan)
        return np.stack([x, y], axis=1)


def arc_points(
    curvature: float, length_m: float = 30.0, n: int = 40, start_m: float = 2.0
) -> np.ndarray:
    """(n, 2) ground points of the path driven at constant curvature 1/r (1/m), from the car ahead."""
    s = np.linspace(start_m, length_m, n)
    k = -curvature if RIGHT_IS_POSITIVE else curvature  # ground y is to the left
    if abs(k) < 1e-9:
        return np.stack([s, np.zeros_like(s)], axis=1)
    return np.stack([np.sin(k * s) / k, (1 - np.cos(k * s)) / k], axis=1)
