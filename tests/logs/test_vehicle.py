"""The bicycle model and camera parameters: hand-computed values, round trips, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilotnet.logs.vehicle import (
    CameraCalibration,
    Vehicle,
    inverse_radius_to_road_wheel,
    road_wheel_to_inverse_radius,
    steering_wheel_to_inverse_radius,
    steering_wheel_to_road_wheel,
)


def test_bicycle_model_by_hand():
    """45 degrees of road wheel on a 2 m wheelbase turns on a 2 m radius: 1/r = 0.5 1/m; a full
    steering-wheel turn (2 pi) at 15:1 is 24 degrees at the road wheel."""
    assert road_wheel_to_inverse_radius(math.pi / 4, 2.0) == pytest.approx(0.5)
    assert steering_wheel_to_road_wheel(2 * math.pi, 15.0) == pytest.approx(math.radians(24))
    v = Vehicle(2.0, 15.0, "test", assumed=False)
    assert steering_wheel_to_inverse_radius(2 * math.pi, v) == pytest.approx(
        math.tan(math.radians(24)) / 2.0
    )


def test_inverse_radius_and_road_wheel_angle_round_trip():
    """1/r -> angle -> 1/r returns the input, left (positive) and right (negative) alike."""
    inv_r = np.linspace(-0.2, 0.2, 9)
    back = road_wheel_to_inverse_radius(inverse_radius_to_road_wheel(inv_r, 2.85), 2.85)
    np.testing.assert_allclose(back, inv_r, atol=1e-15)


def test_vehicle_dict_round_trip_and_bad_values():
    """A vehicle survives to_dict/from_dict; a zero wheelbase is refused."""
    v = Vehicle(3.1, 17.5, "bus", assumed=False)
    assert Vehicle.from_dict(v.to_dict() | {"unknown": 1}) == v
    assert "assumed" in Vehicle().describe()
    with pytest.raises(ValueError):
        Vehicle(0.0, 15.0)


def test_calibration_from_fov_and_dict_round_trip():
    """A 90 degree lens on a 640-pixel-wide image has fx = 320; P defaults to K with a zero column."""
    c = CameraCalibration.from_fov(640, 360, 90.0)
    assert c.K[0] == pytest.approx(320.0) and c.K[2] == 320.0 and c.K[5] == 180.0
    assert c.P[:3] == c.K[:3] and c.P[3] == 0.0 and len(c.P) == 12
    assert CameraCalibration.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="K must hold 9"):
        CameraCalibration(10, 10, (1.0, 2.0))
