"""Closed loop and the driver: exact kinematics, interventions, and a driver that keeps its lane."""

import math

import numpy as np
import pytest

from pilotnet.sim.driver import Driver
from pilotnet.sim.road import Centreline
from pilotnet.sim.scenarios import make_world
from pilotnet.sim.simulation import Simulation, advance
from pilotnet.sim.world import Lighting, Pose, RoadStyle, World


def circle_world(radius: float, length: float = 600.0) -> World:
    ds = 0.25
    k = np.full(int(length / ds) + 1, 1 / radius)
    return World(Centreline.from_curvature(k, ds), RoadStyle(), Lighting(), speed_mps=10.0)


def test_advance_drives_exact_arcs():
    """A quarter circle of radius 20 from the origin heading +x ends at (20, 20) heading +y."""
    p = advance(Pose(0.0, 0.0, 0.0), 1 / 20, math.pi / 2 * 20)
    assert abs(p.x - 20) < 1e-9 and abs(p.y - 20) < 1e-9 and abs(p.yaw - math.pi / 2) < 1e-12
    q = advance(Pose(1.0, 2.0, 0.3), 0.0, 5.0)  # straight
    assert abs(q.x - (1 + 5 * math.cos(0.3))) < 1e-12 and abs(q.y - (2 + 5 * math.sin(0.3))) < 1e-12


def test_steering_the_road_curvature_keeps_the_car_on_the_centre():
    world = circle_world(80.0)
    sim = Simulation(world, render=False)
    for _ in range(200):
        step = sim.step(1 / 80.0)
    assert abs(step.lateral_offset_m) < 1e-6 and abs(step.heading_error_rad) < 1e-9
    assert abs(step.distance_m - 200 * 10.0 / 20) < 1e-9


def test_steering_left_moves_the_car_left_and_intervention_resets_it():
    world = circle_world(1e9)  # straight
    sim = Simulation(world, render=False)
    for _ in range(20):
        step = sim.step(0.01)  # left
    assert step.lateral_offset_m > 0.1 and step.heading_error_rad > 0
    after = sim.intervene()
    assert after.lateral_offset_m == 0 and after.heading_error_rad == 0 and after.interventions == 1
    assert sim.step(0.0).lateral_offset_m == pytest.approx(0.0, abs=1e-9)


def test_render_at_gives_the_frame_of_the_requested_pose():
    world = make_world("grass-edge", 2, 300.0)
    from pilotnet.sim.camera import Camera

    sim = Simulation(world, camera=Camera(width=160, height=90))
    a = sim.render_at(40.0, offset=0.4, yaw=0.05).image
    b = sim.renderer.render(world.pose(40.0, 0.4, 0.05), 40.0, sim.t, labels=False).image
    assert a.shape == (90, 160, 3)
    # Sensor noise differs per call; the scene itself is the same.
    assert np.abs(a.astype(int) - b.astype(int)).mean() < 3.0


@pytest.mark.parametrize("name", ["marked-lanes-cars-crosswalk", "grass-edge", "highway-traffic"])
def test_the_driver_keeps_its_lane_and_its_label_is_the_curvature_it_drives(name):
    """Over 1 km the person stays well within 1 m of the centre; the label is the driven 1/r."""
    world = make_world(name, 7, 1100.0)
    sim = Simulation(world, render=False, substeps=1)
    driver = Driver(world, sim.dt, seed=7)
    offsets = []
    while not sim.done:
        before = sim.pose
        kappa = driver.steer(sim.pose, sim.s, sim.speed)
        sim.step(kappa)
        # Independent check from the two poses: heading change over distance is the curvature.
        driven = (sim.pose.yaw - before.yaw) / (sim.speed * sim.dt)
        assert driven == pytest.approx(kappa, abs=1e-9)
        offsets.append(sim.offset)
    offsets = np.abs(offsets)
    assert offsets.max() < 0.8 and offsets.mean() < 0.3


def test_steering_sign_left_curve_positive():
    """On a road that bends left the driver's steering is positive."""
    world = circle_world(100.0)
    sim = Simulation(world, render=False)
    driver = Driver(world, sim.dt, seed=0)
    ks = []
    for _ in range(300):
        k = driver.steer(sim.pose, sim.s, sim.speed)
        sim.step(k)
        ks.append(k)
    assert np.mean(ks[100:]) == pytest.approx(1 / 100.0, rel=0.15)
