"""Closed loop in the road world: the caller steers (1/r each step), the car moves, the camera renders.

    sim = Simulation(make_world("highway-traffic", seed=1000, length_m=3000))
    step = sim.reset()
    while not sim.done:
        kappa = my_model(step.frame)                 # 1/m, positive turns left
        step = sim.step(kappa)
        if abs(step.lateral_offset_m) > 1.0:
            sim.intervene()                          # back on the lane centre, heading along it

The car is a kinematic point at the camera's ground point: over each step it drives an exact arc of
the given curvature at the world's cruising speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pilotnet.sim.camera import Camera
from pilotnet.sim.render import MAX_DISTANCE_M, Renderer, RenderResult
from pilotnet.sim.world import Pose, World

START_S = 15.0  # where drives start: room behind the car for the renderer's look-back
END_MARGIN_M = 60.0  # drives end this far before the road does


def advance(pose: Pose, curvature: float, distance: float) -> Pose:
    """Drive `distance` metres on an arc of `curvature` (1/m, left positive): exact for any curvature."""
    dpsi = curvature * distance
    chord = distance * float(np.sinc(dpsi / (2 * math.pi)))  # chord of the arc
    mid = pose.yaw + dpsi / 2
    return Pose(pose.x + chord * math.cos(mid), pose.y + chord * math.sin(mid), pose.yaw + dpsi)


@dataclass
class Step:
    """What the caller sees after a reset or a step."""

    t: float  # seconds since the reset
    frame: np.ndarray | None  # uint8 (H, W, 3) RGB, None when rendering is off
    labels: np.ndarray | None  # uint8 (H, W) ground-truth classes, when asked for
    s: float  # metres along the lane centre
    lateral_offset_m: float  # left of the lane centre positive
    heading_error_rad: float  # left of the road direction positive
    road_curvature: float  # 1/m of the lane centre at s
    distance_m: float  # driven since the reset
    interventions: int  # so far


class Simulation:
    """A car in a World, steered by the caller; renders the camera frame after every step."""

    def __init__(
        self,
        world: World,
        camera: Camera | None = None,
        fps: float = 20.0,
        speed_mps: float | None = None,
        render: bool = True,
        labels: bool = False,
        substeps: int = 4,
        renderer: Renderer | None = None,
    ):
        self.world = world
        self.camera = camera or (renderer.camera if renderer else Camera())
        self.dt = 1.0 / fps
        self.speed = float(speed_mps if speed_mps is not None else world.speed_mps)
        self.render_frames = render
        self.labels = labels
        self.substeps = max(1, int(substeps))
        self.renderer = renderer or (Renderer(world, self.camera) if render else None)
        self.reset()

    # --- state ----------------------------------------------------------------------------------

    def reset(self, s: float = START_S, offset: float = 0.0, yaw: float = 0.0) -> Step:
        """Put the car at arc length s, `offset` m left of the centre, `yaw` rad left of the road."""
        self.t = 0.0
        self.distance = 0.0
        self.interventions = 0
        self.pose = self.world.pose(s, offset, yaw)
        self.s, self.offset, self.heading_error = self.world.road_frame(self.pose, s)
        return self.observe()

    def intervene(self) -> Step:
        """A person takes over: the car goes back to the lane centre, heading along the road."""
        self.interventions += 1
        self.pose = self.world.pose(self.s)
        self.offset, self.heading_error = 0.0, 0.0
        return self.observe()

    @property
    def done(self) -> bool:
        """True once the car is within the end margin of the road."""
        return self.s >= self.world.length - END_MARGIN_M

    def step(self, curvature: float) -> Step:
        """Drive one frame interval with the wheels held at `curvature` (1/m, left positive)."""
        piece = self.speed * self.dt / self.substeps
        for _ in range(self.substeps):
            self.pose = advance(self.pose, float(curvature), piece)
            self.s, self.offset, self.heading_error = self.world.road_frame(
                self.pose, self.s + piece
            )
        self.t += self.dt
        self.distance += self.speed * self.dt
        return self.observe()

    def observe(self) -> Step:
        """The current state, with the camera frame rendered from the current pose."""
        res = self.render() if self.render_frames else None
        return Step(
            t=self.t,
            frame=res.image if res else None,
            labels=res.labels if res else None,
            s=self.s,
            lateral_offset_m=self.offset,
            heading_error_rad=self.heading_error,
            road_curvature=float(self.world.centreline.curvature_at(self.s)),
            distance_m=self.distance,
            interventions=self.interventions,
        )

    def render(
        self, pose: Pose | None = None, s: float | None = None, labels: bool | None = None
    ) -> RenderResult:
        """The view from `pose` (default: the car's) at the current time."""
        if self.renderer is None:
            self.renderer = Renderer(self.world, self.camera)
        lab = self.labels if labels is None else labels
        return self.renderer.render(
            pose or self.pose, self.s if s is None else s, self.t, labels=lab
        )

    def render_at(
        self, s: float, offset: float = 0.0, yaw: float = 0.0, labels: bool = False
    ) -> RenderResult:
        """The exact view of a car at arc length s, `offset` m left of the centre, `yaw` rad left
        of the road, at the current time: for augmentation by rendering instead of warping."""
        return self.render(self.world.pose(s, offset, yaw), s, labels)


__all__ = ["MAX_DISTANCE_M", "Simulation", "Step", "advance"]
