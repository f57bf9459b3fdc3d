"""A driver that steers like a person: look-ahead (pure pursuit) with reaction delay, lag and noise.

Each step the driver picks a point on its intended path `lookahead_s` seconds ahead (at least
`min_lookahead_m`) and asks for the curvature of the circle through it (pure pursuit: 2 y / l^2 in
the car's frame). The intended path is the lane centre plus a slow, small wander (an
Ornstein-Uhlenbeck offset, as people do not hold the exact centre). The request reaches the wheels
after a reaction delay and through a first-order lag, and carries a little steering noise.

Sign convention, everywhere in the sim: curvature = 1/r in 1/m, positive turns left
(counter-clockwise seen from above); lateral offsets are positive to the left of the lane centre.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from pilotnet.sim.world import Pose, World


@dataclass(frozen=True)
class DriverParams:
    """How the simulated person drives; the defaults give smooth, slightly imperfect lane keeping."""

    lookahead_s: float = 0.9  # preview time to the aim point
    min_lookahead_m: float = 7.0
    reaction_delay_s: float = 0.2  # from seeing to turning the wheel
    lag_s: float = 0.15  # the wheel follows the request with this time constant
    noise: float = 0.0006  # 1/m, std of the steering noise (an OU process, 0.5 s correlation)
    wander_m: float = 0.15  # std of the slow drift of the intended lateral position
    wander_s: float = 6.0  # correlation time of that drift
    max_curvature: float = 0.2  # 1/m: a 5 m turning radius is the car's lock

    def to_dict(self) -> dict:
        return asdict(self)


class Driver:
    """Stateful driver for one drive; call `steer` once per time step."""

    def __init__(self, world: World, dt: float, params: DriverParams | None = None, seed: int = 0):
        self.world, self.dt = world, dt
        self.p = params or DriverParams()
        self.rng = np.random.default_rng(seed)
        n = max(0, int(round(self.p.reaction_delay_s / dt)))
        self._pending: deque[float] = deque([0.0] * n)
        self.curvature = 0.0  # what the wheels do now
        self._noise = 0.0
        self._wander = 0.0

    def reset(self, curvature: float = 0.0) -> None:
        """Forget pending commands (after an intervention puts the car back on the centre)."""
        self._pending = deque([curvature] * len(self._pending))
        self.curvature = curvature

    def _ou(self, x: float, tau: float, std: float) -> float:
        a = math.exp(-self.dt / tau)
        return a * x + math.sqrt(1 - a * a) * std * float(self.rng.standard_normal())

    def steer(self, pose: Pose, s: float, speed: float) -> float:
        """The curvature (1/m, left positive) the wheels hold for the next step."""
        p, w = self.p, self.world
        self._wander = self._ou(self._wander, p.wander_s, p.wander_m)
        self._noise = self._ou(self._noise, 0.5, p.noise)
        look = max(p.min_lookahead_m, p.lookahead_s * speed)
        # The aim point: on the intended path, `look` metres ahead along the road (close to
        # `look` metres away for the curvatures of roads).
        ax, ay, _ = w.centreline.to_world(min(s + look, w.length), self._wander)
        c, sn = math.cos(pose.yaw), math.sin(pose.yaw)
        dx, dy = float(ax) - pose.x, float(ay) - pose.y
        lx, ly = c * dx + sn * dy, -sn * dx + c * dy
        request = 2.0 * ly / max(lx * lx + ly * ly, 1e-6)
        self._pending.append(request)
        seen = self._pending.popleft()
        a = 1.0 - math.exp(-self.dt / p.lag_s) if p.lag_s > 0 else 1.0
        self.curvature += a * (seen - self.curvature)
        out = self.curvature + self._noise
        return float(np.clip(out, -p.max_curvature, p.max_curvature))
