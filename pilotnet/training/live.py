"""A closed-loop drive taken one control step at a time: the network or a person steers, the car
can be pushed sideways and the light changed, and the paper's counters follow as it drives.

`pilotnet.training.simdrives.drive_world` drives a whole road in one call; a `LiveDrive` is the
same loop cut into steps for a caller that decides each one (the explorer's Drive mode):

    drive = LiveDrive(DriveSetup("grass-edge", seed=12345, rate_hz=20))
    while not drive.done:
        kappa = my_model(drive.frame)               # 1/m, positive turns left
        step = drive.step(kappa)                    # or drive.step(kappa, human=0.02)

As in `evaluate`, a step that ends more than 1 m from the lane centre while the network steers is
an intervention: it is counted and the car is put back on the centre line. While a person steers
nothing is counted and nothing is put back; the autonomy is charged over the network's own time.
Every method is safe to call from any thread (one lock per drive).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from pilotnet.errors import PilotNetError
from pilotnet.training.evaluate import INTERVENTION_DISTANCE_M, autonomy

LIGHTS = ("sunny", "overcast", "dusk")  # the road world's lighting kinds (`scenarios.lighting`)
MIN_RATE_HZ, MAX_RATE_HZ = 2.0, 60.0
MAX_PUSH_M = 3.0  # the furthest sideways push accepted: a lane and a bit
DEFAULT_ROAD_M = 6000.0


@dataclass(frozen=True)
class DriveSetup:
    """Which world, at which control rate (one frame, one decision per 1/rate_hz s of sim time)."""

    scenario: str = "mixed-random"
    seed: int = 10_000
    rate_hz: float = 20.0
    road_m: float = DEFAULT_ROAD_M
    light: str | None = None  # one of LIGHTS; None: the light the seed drew

    def __post_init__(self) -> None:
        if not MIN_RATE_HZ <= self.rate_hz <= MAX_RATE_HZ:
            raise PilotNetError(
                f"control rate must be {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz, not {self.rate_hz!r}"
            )
        if self.light is not None and self.light not in LIGHTS:
            raise PilotNetError(f"light must be one of {', '.join(LIGHTS)}, not {self.light!r}")


@dataclass(frozen=True)
class ControlStep:
    """One control step: the frame decided on, what the network said, what the wheels did."""

    index: int  # 0 for the first step of the drive
    t: float  # sim seconds at the frame (since the start)
    frame: np.ndarray  # uint8 (H, W, 3) RGB, the camera frame the decision was made on
    network: float  # the network's steering, 1/m, left positive
    applied: float  # what the wheels held over the step (the person's when they steered)
    human: bool  # a person steered this step
    lateral_offset_m: float  # at the frame, left of the lane centre positive
    heading_error_rad: float
    road_curvature: float
    s: float
    intervened: bool  # the step ended more than 1 m off and the car was put back


@dataclass(frozen=True)
class Counters:
    """The drive so far: the paper's autonomy over the time the network steered."""

    time_s: float
    distance_m: float
    network_s: float  # of time_s, steered by the network
    interventions: int
    steps: int
    lateral_offset_m: float

    @property
    def autonomy(self) -> float | None:
        """(1 - interventions * 6 s / network time) * 100; None before the network steered."""
        return autonomy(self.interventions, self.network_s) if self.network_s > 0 else None


def relit(world, light: str):
    """A copy of `world` under another light (its sun keeps its azimuth); the geometry is shared."""
    from pilotnet.sim.scenarios import lighting

    lit = lighting(np.random.default_rng(world.seed), light)
    lit = dataclasses.replace(lit, sun_azimuth=world.lighting.sun_azimuth)
    # Own lists: World sorts its statics in place, and the renderer reads the old ones meanwhile.
    return dataclasses.replace(
        world, lighting=lit, statics=list(world.statics), traffic=list(world.traffic)
    )


class LiveDrive:
    """A car in a road world stepped by the caller, with take-over, pushes and light changes."""

    def __init__(self, setup: DriveSetup, camera=None):
        from pilotnet.sim.camera import Camera
        from pilotnet.sim.scenarios import make_world
        from pilotnet.sim.simulation import Simulation

        self.setup = setup
        self.camera = camera or Camera()
        world = self.drawn = make_world(setup.scenario, setup.seed, setup.road_m)
        if setup.light is not None and setup.light != world.lighting.name:
            world = relit(world, setup.light)
        self.sim = Simulation(world, self.camera, fps=setup.rate_hz)
        self._lock = threading.Lock()
        self._obs = self.sim.reset()
        self._index = 0
        self._network_s = 0.0

    @property
    def world(self):
        return self.sim.world

    @property
    def light(self) -> str:
        return self.sim.world.lighting.name

    @property
    def frame(self) -> np.ndarray:
        """The camera frame the next step decides on."""
        assert self._obs.frame is not None  # the simulation renders
        return self._obs.frame

    @property
    def done(self) -> bool:
        """The end of the road is near."""
        return self.sim.done

    def step(self, network: float, human: float | None = None) -> ControlStep:
        """Drive one control interval with `human`'s steering when given, else `network`'s."""
        with self._lock:
            obs, k = self._obs, self._index
            applied = float(network if human is None else human)
            if not math.isfinite(applied):
                raise PilotNetError(f"steering must be a finite number, not {applied!r}")
            nxt = self.sim.step(applied)
            intervened = human is None and abs(nxt.lateral_offset_m) > INTERVENTION_DISTANCE_M
            if intervened:
                nxt = self.sim.intervene()
            if human is None:
                self._network_s += self.sim.dt
            self._obs, self._index = nxt, k + 1
        assert obs.frame is not None
        return ControlStep(
            k,
            obs.t,
            obs.frame,
            float(network),
            applied,
            human is not None,
            obs.lateral_offset_m,
            obs.heading_error_rad,
            obs.road_curvature,
            obs.s,
            intervened,
        )

    def push(self, offset_m: float) -> float:
        """Move the car `offset_m` sideways (left positive), heading kept: the paper's test of
        recovery. Returns the car's new offset from the lane centre."""
        if not (math.isfinite(offset_m) and abs(offset_m) <= MAX_PUSH_M):
            raise PilotNetError(f"a push is at most {MAX_PUSH_M:g} m either way, not {offset_m!r}")
        with self._lock:
            sim = self.sim
            sim.pose = sim.world.pose(sim.s, sim.offset + offset_m, sim.heading_error)
            sim.s, sim.offset, sim.heading_error = sim.world.road_frame(sim.pose, sim.s)
            self._obs = sim.observe()
            return sim.offset

    def lit(self, light: str | None) -> tuple:
        """This drive's world under another light (one of LIGHTS; None: the one the seed drew)
        and its renderer, for `use_light`: built apart (under a second), so the steps can go on
        meanwhile."""
        if light is not None and light not in LIGHTS:
            raise PilotNetError(f"light must be one of {', '.join(LIGHTS)}, not {light!r}")
        from pilotnet.sim.render import Renderer

        world = relit(self.drawn, light) if light is not None else self.drawn
        return world, Renderer(world, self.camera)

    def use_light(self, lit: tuple) -> None:
        """Drive on under the light `lit` made; the road and the car stay where they are."""
        with self._lock:
            self.sim.world, self.sim.renderer = lit
            self._obs = self.sim.observe()

    def counters(self) -> Counters:
        with self._lock:
            sim = self.sim
            return Counters(
                sim.t, sim.distance, self._network_s, sim.interventions, self._index, sim.offset
            )


class Pacer:
    """Ticks at a fixed rate. A late tick is run at once, never skipped; after falling a whole
    period behind the schedule starts again from now (the drive then runs slower than real time,
    step for step, rather than in a burst)."""

    def __init__(self, rate_hz: float, clock=time.monotonic, sleep=time.sleep):
        self.period = 1.0 / rate_hz
        self._clock, self._sleep = clock, sleep
        self.restart()

    def restart(self) -> None:
        self._next = self._clock()
        self.late = 0  # ticks that came a whole period late

    def wait(self, stop: threading.Event | None = None) -> None:
        """Return at the next tick (at once when late); `stop` ends the wait early."""
        now = self._clock()
        if self._next > now:
            if stop is not None:
                stop.wait(self._next - now)
            else:
                self._sleep(self._next - now)
        elif now - self._next > self.period:
            self._next = now
            self.late += 1
        self._next += self.period
