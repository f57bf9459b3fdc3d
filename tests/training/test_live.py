"""A live drive stepped one control step at a time: its rate, its counters, take-over, pushes and
light changes, checked against the lane-keeping label and the paper's formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilotnet.errors import PilotNetError
from pilotnet.training.evaluate import INTERVENTION_DISTANCE_M
from pilotnet.training.live import DriveSetup, LiveDrive, Pacer
from pilotnet.training.simdrives import lane_label

SETUP = DriveSetup("grass-edge", seed=10_123, rate_hz=10.0, road_m=800.0)


@pytest.fixture(scope="module")
def drive_factory():
    return lambda setup=SETUP: LiveDrive(setup)


def lane_keeper(drive: LiveDrive) -> float:
    """The training label from the car's true state: what a perfect network would say."""
    sim = drive.sim
    kappa_road = float(sim.world.centreline.curvature_at(sim.s))
    return lane_label(kappa_road, sim.offset, sim.heading_error, sim.speed)


def test_a_model_that_always_steers_hard_left_leaves_the_lane_and_is_counted(drive_factory):
    left, keeper = drive_factory(), drive_factory()
    flagged = 0
    for _ in range(60):
        step = left.step(0.05)  # 1/m: a 20 m radius to the left
        flagged += step.intervened
        keeper.step(lane_keeper(keeper))
    c = left.counters()
    assert c.interventions == flagged >= 5  # 1 m off after about 6 m at 1/20 m
    assert keeper.counters().interventions == 0, "the same road kept by the label: none"
    assert c.time_s == pytest.approx(60 / SETUP.rate_hz) == c.network_s
    assert c.autonomy == pytest.approx((1 - c.interventions * 6.0 / c.time_s) * 100)
    assert abs(c.lateral_offset_m) <= INTERVENTION_DISTANCE_M, "put back on the lane each time"


def test_a_person_steering_is_never_counted_and_the_network_is_charged_on_hand_back(
    drive_factory,
):
    d = drive_factory()
    for _ in range(30):
        step = d.step(0.0, human=0.05)
        assert step.human and step.applied == 0.05 and step.network == 0.0
    c = d.counters()
    assert c.interventions == 0 and c.network_s == 0 and c.autonomy is None
    assert abs(c.lateral_offset_m) > INTERVENTION_DISTANCE_M, "the person drove off: left there"
    step = d.step(0.0)  # handed back while 1 m off: the first network step is an intervention
    assert step.intervened and d.counters().interventions == 1
    assert d.counters().network_s == pytest.approx(1 / SETUP.rate_hz)


def test_a_push_moves_the_car_sideways_and_the_next_frame_sees_it(drive_factory):
    d = drive_factory()
    d.step(lane_keeper(d))
    before, frame = d.sim.offset, d.frame.copy()
    after = d.push(0.8)
    assert after == pytest.approx(before + 0.8, abs=0.02)
    assert np.abs(d.frame.astype(int) - frame).mean() > 1.0, "the camera moved with the car"
    with pytest.raises(PilotNetError, match="at most"):
        d.push(10.0)
    with pytest.raises(PilotNetError, match="at most"):
        d.push(math.nan)


def test_recovery_after_a_push_by_the_lane_keeper_returns_to_the_centre(drive_factory):
    d = drive_factory()
    d.push(0.7)
    for _ in range(40):  # 4 s at 10 Hz; the label returns in 2 s
        d.step(lane_keeper(d))
    assert abs(d.sim.offset) < 0.15 and d.counters().interventions == 0


def test_a_light_change_keeps_the_road_and_changes_the_frame(drive_factory):
    d = drive_factory()
    first, s = d.frame.copy(), d.sim.s
    target = "dusk" if d.light != "dusk" else "overcast"
    d.use_light(d.lit(target))
    assert d.light == target and d.sim.s == s
    assert d.frame.mean() != pytest.approx(first.mean(), abs=1.0)
    d.use_light(d.lit(None))
    assert d.light == d.drawn.lighting.name
    with pytest.raises(PilotNetError, match="light must be one of"):
        d.lit("fog")


def test_a_setup_outside_its_ranges_is_refused():
    with pytest.raises(PilotNetError, match="control rate"):
        DriveSetup(rate_hz=0.0)
    with pytest.raises(PilotNetError, match="light"):
        DriveSetup(light="<b>night</b>")


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.now += dt


def test_the_pacer_ticks_at_its_rate_and_never_skips_a_late_tick():
    clock = FakeClock()
    pacer = Pacer(20.0, clock=clock, sleep=clock.sleep)
    ticks = []
    for _ in range(10):
        pacer.wait()
        ticks.append(clock.now)
    assert np.diff(ticks) == pytest.approx([0.05] * 9)
    clock.now += 1.0  # a step that took a second: the next tick comes at once, counted late
    pacer.wait()
    assert clock.now == pytest.approx(ticks[-1] + 1.0) and pacer.late == 1
    pacer.wait()
    assert clock.now == pytest.approx(ticks[-1] + 1.05), "then on schedule again, no burst"
