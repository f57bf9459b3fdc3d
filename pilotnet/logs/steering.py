"""Steering from log messages: the dialects, their units, and 1/r aligned to each frame's time."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from pilotnet.logs.vehicle import (
    Vehicle,
    road_wheel_to_inverse_radius,
    steering_wheel_to_inverse_radius,
)

STEERING_KINDS = {
    "pilotnet/Steering": "pilotnet",
    "ackermann_msgs/AckermannDriveStamped": "ackermann_stamped",
    "ackermann_msgs/AckermannDrive": "ackermann",
    "dbw_mkz_msgs/SteeringReport": "dbw",
    "std_msgs/Float32": "float",
    "std_msgs/Float64": "float",
}
SteeringUnit = Literal[
    "1/m", "road_wheel_rad", "road_wheel_deg", "steering_wheel_rad", "steering_wheel_deg"
]
STEERING_UNITS: tuple[SteeringUnit, ...] = get_args(SteeringUnit)


def align_steering(
    frame_times_ns: np.ndarray, sample_times_ns: np.ndarray, values: np.ndarray, max_gap_ns: int
) -> np.ndarray:
    """Steering at each frame time: linear interpolation between the samples before and after;
    NaN where those two are more than `max_gap_ns` apart, or beyond the ends by more than half of it.
    A frame at exactly a sample's time takes that sample.
    """
    t = np.asarray(frame_times_ns, np.int64)
    out = np.full(t.shape, np.nan)
    st = np.asarray(sample_times_ns, np.int64)
    v = np.asarray(values, np.float64)
    keep = np.isfinite(v)
    st, v = st[keep], v[keep]
    if st.size == 0:
        return out
    order = np.argsort(st, kind="stable")
    st, v = st[order], v[order]
    j = np.searchsorted(st, t, side="right")  # st[j-1] <= t < st[j]
    inside = (j > 0) & (j < st.size)
    jj = np.clip(j, 1, max(st.size - 1, 1))
    t0, t1 = st[jj - 1], st[np.minimum(jj, st.size - 1)]
    gap = (t1 - t0).astype(np.float64)
    w = np.where(gap > 0, (t - t0) / np.where(gap > 0, gap, 1.0), 0.0)
    interp = v[jj - 1] + w * (v[np.minimum(jj, st.size - 1)] - v[jj - 1])
    ok = inside & (gap <= max_gap_ns)
    out[ok] = interp[ok]
    # A frame logged at the very time of a sample takes that sample, whatever the gaps around it.
    exact = (j > 0) & (st[np.maximum(j - 1, 0)] == t)
    out[exact] = v[np.maximum(j - 1, 0)][exact]
    # At the ends (and exactly on the last sample) hold the nearest sample for half a gap.
    half = max_gap_ns / 2
    before = j == 0
    out[before & (st[0] - t <= half)] = v[0]
    after = j == st.size
    out[after & (t - st[-1] <= half)] = v[-1]
    return out


@dataclass
class SteeringSource:
    """Where a recording's steering comes from and how it became 1/r."""

    topic: str
    schema: str
    quantity: str  # what the log stores, e.g. "road-wheel angle (rad)"
    unit: str = "1/m"
    vehicle: Vehicle | None = None  # the bicycle model used, None when the log stores 1/r
    assumptions: list[str] = field(default_factory=list)

    def describe(self) -> str:
        s = f"{self.topic} ({self.schema}): {self.quantity}"
        if not self.quantity.startswith("inverse"):
            s += " -> inverse turning radius (1/m)"
        if self.vehicle is not None:
            s += f" via {self.vehicle.describe()}"
        return s


def guess_float_unit(topic: str) -> str:
    t = topic.lower()
    if "curvature" in t or "radius" in t or "inverse" in t:
        return "1/m"
    if "steering_wheel" in t or "wheel_angle" in t and "road" not in t:
        return "steering_wheel_rad"
    return "road_wheel_rad"


UNIT_QUANTITY = {
    "1/m": "inverse turning radius (1/m)",
    "road_wheel_rad": "road-wheel angle (rad)",
    "road_wheel_deg": "road-wheel angle (deg)",
    "steering_wheel_rad": "steering-wheel angle (rad)",
    "steering_wheel_deg": "steering-wheel angle (deg)",
}


def to_inverse_radius(value: float, unit: str, vehicle: Vehicle) -> float:
    if unit == "1/m":
        return float(value)
    if unit.endswith("_deg"):
        value = math.radians(value)
    if unit.startswith("road_wheel"):
        return float(road_wheel_to_inverse_radius(value, vehicle.wheelbase_m))
    return float(steering_wheel_to_inverse_radius(value, vehicle))


def json_steering(msg: dict) -> tuple[float, str] | None:
    """(value, unit) from a JSON steering message, by its keys."""
    if not isinstance(msg, dict):
        return None
    for key, unit in (
        ("inverse_turning_radius", "1/m"),
        ("curvature", "1/m"),
        ("road_wheel_angle", "road_wheel_rad"),
        ("steering_wheel_angle", "steering_wheel_rad"),
        ("steering_angle", "road_wheel_rad"),
    ):
        if isinstance(msg.get(key), (int, float)):
            return float(msg[key]), unit
    if isinstance(msg.get("drive"), dict):
        return json_steering(msg["drive"])
    return None
