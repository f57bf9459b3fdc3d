"""The road world: a centreline, the road's cross-section, things beside and on it, and the light.

Everything is in the road frame where that is natural: s metres along the centreline (the centre of
the lane the car drives in) and d metres to its left. A `World` is plain data built by a scenario
(`pilotnet.sim.scenarios`) from a seed; the renderer and the simulation only read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pilotnet.sim.road import Centreline

WHITE = (236, 236, 230)
YELLOW = (226, 180, 40)


@dataclass(frozen=True)
class Marking:
    """One painted line along the road at lateral position d (its centre)."""

    d: float  # metres left of the ego lane centre
    style: str = "solid"  # "solid", "dashed" or "double" (two solid lines 0.12 m apart)
    color: tuple[int, int, int] = WHITE
    width: float = 0.15  # metres, each line
    dash_m: float = 3.0  # dashed: painted length
    gap_m: float = 9.0  # dashed: gap length


@dataclass(frozen=True)
class RoadStyle:
    """The cross-section: lanes, markings and what lies beyond the edges."""

    lane_width: float = 3.5
    lanes_right: int = 0  # lanes right of the ego lane (same direction)
    lanes_left: int = 1  # lanes left of the ego lane
    oncoming_left: bool = True  # the left lanes carry oncoming traffic (a two-way road)
    markings: tuple[Marking, ...] = ()
    shoulder_m: float = 0.3  # asphalt between the outer lane's edge and the road edge
    edge: str = "curb"  # "curb", "gravel" or "grass"
    edge_width_m: float = 0.25  # the curb's or gravel shoulder's width (grass: the labelled band)
    sidewalk_m: float = 0.0  # paved strip beyond a curb (label "other")
    asphalt: tuple[int, int, int] = (92, 92, 96)
    terrain: tuple[int, int, int] = (86, 122, 58)  # lawn / field colour beyond the edge
    curb_color: tuple[int, int, int] = (170, 168, 160)
    gravel_color: tuple[int, int, int] = (142, 132, 112)
    sidewalk_color: tuple[int, int, int] = (150, 148, 142)
    wear: float = 0.5  # 0..1, how patchy the asphalt looks

    @property
    def right_edge(self) -> float:
        """d of the road's right edge (where asphalt ends)."""
        return -self.lane_width / 2 - self.lanes_right * self.lane_width - self.shoulder_m

    @property
    def left_edge(self) -> float:
        return self.lane_width / 2 + self.lanes_left * self.lane_width + self.shoulder_m


@dataclass(frozen=True)
class Lighting:
    """Sky, sun and haze. Sun direction is in world coordinates."""

    name: str = "sunny"
    sky_top: tuple[int, int, int] = (70, 130, 215)
    sky_horizon: tuple[int, int, int] = (190, 215, 240)
    haze: tuple[int, int, int] = (185, 200, 215)
    sun_azimuth: float = 0.8  # radians, counter-clockwise from world X
    sun_elevation: float = 0.6  # radians above the horizon
    shadow: float = 0.45  # how much a cast shadow darkens the ground (0 = none)
    exposure: float = 1.0  # multiplies every surface colour
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per channel, after exposure
    treeline: tuple[int, int, int] = (52, 78, 50)


@dataclass
class Thing:
    """An object in the world: a vehicle or a plant, placed in road coordinates.

    Vehicles are boxes `size` = (length, width, height); plants use size[0] as their radius and
    size[2] as their height. Moving things advance `speed` m/s along s (negative: oncoming, which
    also turns them around).
    """

    kind: str  # "car", "van", "construction", "tree", "bush"
    s: float
    d: float
    size: tuple[float, float, float]
    color: tuple[int, int, int]
    speed: float = 0.0
    yaw: float = 0.0  # relative to the road heading
    wobble_m: float = 0.0  # a lead car's gap varies by this much (sinusoid, 20 s period)
    phase: float = 0.0

    def s_at(self, t: float) -> float:
        return (
            self.s + self.speed * t + self.wobble_m * math.sin(2 * math.pi * t / 20.0 + self.phase)
        )


@dataclass(frozen=True)
class Pose:
    """The car in the world: position of the camera's ground point and heading (rad, CCW)."""

    x: float
    y: float
    yaw: float


@dataclass
class World:
    """A road world: geometry, style, light, static and moving things, crosswalks."""

    centreline: Centreline
    style: RoadStyle
    lighting: Lighting
    statics: list[Thing] = field(default_factory=list)  # sorted by s
    traffic: list[Thing] = field(default_factory=list)
    crosswalks: np.ndarray = field(default_factory=lambda: np.zeros(0))  # s where each one starts
    crosswalk_m: float = 4.0  # length along the road
    crosswalk_bar_m: float = 0.5  # stripe width (and gap)
    speed_mps: float = 12.0  # the driver's cruising speed
    scenario: str = "custom"
    seed: int = 0
    texture_seed: int = 0

    def __post_init__(self) -> None:
        self.statics.sort(key=lambda t: t.s)
        self._static_s = np.array([t.s for t in self.statics])

    @property
    def length(self) -> float:
        return self.centreline.length

    def pose(self, s: float, offset: float = 0.0, yaw: float = 0.0) -> Pose:
        """The car at arc length s, `offset` m left of the lane centre, heading `yaw` rad left of the road."""
        x, y, h = self.centreline.to_world(s, offset)
        return Pose(float(x), float(y), float(h) + yaw)

    def road_frame(self, pose: Pose, s_guess: float) -> tuple[float, float, float]:
        """(s, lateral offset m left of the lane centre, heading error rad left) of a pose."""
        s, d = self.centreline.to_road(pose.x, pose.y, s_guess)
        _, _, h = self.centreline.sample(s)
        err = (pose.yaw - float(h) + math.pi) % (2 * math.pi) - math.pi
        return float(s), float(d), err

    def things_between(self, s_lo: float, s_hi: float, t: float) -> list[Thing]:
        """Static things with s in [s_lo, s_hi] and moving ones there at time t."""
        i0, i1 = np.searchsorted(self._static_s, [s_lo, s_hi])
        out = self.statics[i0:i1]
        out += [m for m in self.traffic if s_lo <= m.s_at(t) <= s_hi]
        return out

    def describe(self) -> dict:
        """A JSON-ready summary for a recording's metadata."""
        st = self.style
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            "length_m": round(self.length, 1),
            "lane_width_m": st.lane_width,
            "lanes": 1 + st.lanes_left + st.lanes_right,
            "ego_lane": "rightmost"
            if st.lanes_right == 0
            else f"{st.lanes_right} lanes from the right",
            "oncoming_left": st.oncoming_left,
            "markings": [
                {"d_m": m.d, "style": m.style, "color": "yellow" if m.color == YELLOW else "white"}
                for m in st.markings
            ],
            "edge": st.edge,
            "lighting": self.lighting.name,
            "speed_mps": self.speed_mps,
            "crosswalks": len(self.crosswalks),
            "statics": len(self.statics),
            "traffic": len(self.traffic),
        }
