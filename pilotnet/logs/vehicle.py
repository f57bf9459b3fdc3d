"""Vehicle and camera parameters: the bicycle model that turns steering angles into 1/r, and intrinsics.

PilotNet predicts the inverse turning radius 1/r (1/m), which does not depend on the car's geometry.
Logs record angles instead: the road-wheel angle (ackermann_msgs) or the steering-wheel angle
(dbw_mkz_msgs, the Udacity real-car data). The kinematic bicycle model links them:

    road_wheel_angle = steering_wheel_angle / steering_ratio
    1/r              = tan(road_wheel_angle) / wheelbase
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

# A Lincoln MKZ, the car of Udacity's real-car logs (dbw_mkz_msgs): 2.85 m wheelbase, 14.8:1.
DEFAULT_WHEELBASE_M = 2.85
DEFAULT_STEERING_RATIO = 14.8
# The Udacity simulator maps its normalised command -1..1 to a front-wheel angle of +-25 degrees.
UDACITY_SIM_MAX_ANGLE_RAD = math.radians(25.0)


@dataclass(frozen=True)
class Vehicle:
    """The geometry the bicycle model needs; `assumed` says the values are defaults, not measured."""

    wheelbase_m: float = DEFAULT_WHEELBASE_M
    steering_ratio: float = DEFAULT_STEERING_RATIO
    name: str = "Lincoln MKZ (default)"
    assumed: bool = True

    def __post_init__(self) -> None:
        if not (self.wheelbase_m > 0 and self.steering_ratio > 0):
            raise ValueError(f"wheelbase and steering ratio must be positive, got {self}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Vehicle:
        keys = {"wheelbase_m", "steering_ratio", "name", "assumed"}
        return cls(**{k: v for k, v in d.items() if k in keys})

    def describe(self) -> str:
        how = "assumed" if self.assumed else "from the recording"
        return (
            f"bicycle model, wheelbase {self.wheelbase_m:g} m, steering ratio "
            f"{self.steering_ratio:g}:1 ({self.name}, {how})"
        )


def road_wheel_to_inverse_radius(angle_rad, wheelbase_m: float):
    """Road-wheel angle (rad, left positive) -> inverse turning radius 1/r (1/m, left positive)."""
    return np.tan(angle_rad) / wheelbase_m


def inverse_radius_to_road_wheel(inv_r, wheelbase_m: float):
    """Inverse turning radius (1/m) -> road-wheel angle (rad): the bicycle model backwards."""
    return np.arctan(np.asarray(inv_r) * wheelbase_m)


def steering_wheel_to_road_wheel(angle_rad, steering_ratio: float):
    """Steering-wheel angle (rad) -> road-wheel angle (rad) through a constant steering ratio."""
    return np.asarray(angle_rad) / steering_ratio


def steering_wheel_to_inverse_radius(angle_rad, vehicle: Vehicle):
    """Steering-wheel angle (rad) -> 1/r (1/m) for a vehicle."""
    return road_wheel_to_inverse_radius(
        steering_wheel_to_road_wheel(angle_rad, vehicle.steering_ratio), vehicle.wheelbase_m
    )


@dataclass(frozen=True)
class CameraCalibration:
    """Pinhole intrinsics as foxglove.CameraCalibration / sensor_msgs CameraInfo spell them."""

    width: int
    height: int
    K: tuple[float, ...]  # 3x3 row-major: fx 0 cx / 0 fy cy / 0 0 1
    D: tuple[float, ...] = ()
    distortion_model: str = "plumb_bob"
    R: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    P: tuple[float, ...] = field(default=())  # 3x4; empty means K with a zero fourth column
    frame_id: str = "camera"

    def __post_init__(self) -> None:
        if len(self.K) != 9:
            raise ValueError(f"K must hold 9 numbers (3x3 row-major), got {len(self.K)}")
        if not self.P:
            k = self.K
            object.__setattr__(
                self, "P", (k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0)
            )

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, frame_id: str = "camera"):
        """An ideal pinhole camera of a horizontal field of view, centred, square pixels."""
        fx = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(
            width,
            height,
            (fx, 0.0, width / 2, 0.0, fx, height / 2, 0.0, 0.0, 1.0),
            frame_id=frame_id,
        )

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("K", "D", "R", "P"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: dict) -> CameraCalibration:
        keys = {"width", "height", "K", "D", "distortion_model", "R", "P", "frame_id"}
        kw = {k: v for k, v in d.items() if k in keys}
        for k in ("K", "D", "R", "P"):
            if k in kw:
                kw[k] = tuple(float(x) for x in kw[k])
        return cls(**kw)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())
