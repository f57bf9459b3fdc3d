"""Named scenarios: seeded recipes that build a World (road, markings, edges, things, light).

Each scenario fixes the character of the road (the paper's Figure 4 scenes, a highway, ...) and
draws the rest from the seed: the curvature profile, colours, object placement, light. The same
(name, seed, length) always gives the same world.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pilotnet.errors import PilotNetError
from pilotnet.sim.road import Centreline, smooth_curvature_profile
from pilotnet.sim.world import WHITE, YELLOW, Lighting, Marking, RoadStyle, Thing, World

DS = 0.25  # centreline sample spacing (m)

CAR_COLORS = [
    (190, 30, 30), (30, 60, 150), (220, 220, 220), (40, 40, 44), (120, 120, 128),
    (160, 160, 165), (20, 90, 60), (200, 160, 40), (90, 30, 30), (240, 240, 235),
]  # fmt: skip


@dataclass(frozen=True)
class Scenario:
    """A named world recipe."""

    name: str
    description: str
    build: Callable[[np.random.Generator, float], dict]  # -> World keyword arguments


def lighting(rng: np.random.Generator, name: str | None = None) -> Lighting:
    """Sunny, overcast or dusk, with a random sun direction."""
    name = name or str(rng.choice(["sunny", "sunny", "overcast", "dusk"]))
    az = float(rng.uniform(-math.pi, math.pi))
    if name == "sunny":
        return Lighting("sunny", sun_azimuth=az, sun_elevation=float(rng.uniform(0.5, 1.1)))
    if name == "overcast":
        return Lighting(
            "overcast",
            sky_top=(150, 156, 166),
            sky_horizon=(196, 198, 202),
            haze=(188, 190, 194),
            sun_azimuth=az,
            sun_elevation=1.2,
            shadow=0.12,
            exposure=0.9,
            tint=(0.98, 1.0, 1.04),
            treeline=(60, 72, 62),
        )
    if name == "dusk":
        return Lighting(
            "dusk",
            sky_top=(40, 50, 95),
            sky_horizon=(235, 150, 90),
            haze=(170, 128, 110),
            sun_azimuth=az,
            sun_elevation=float(rng.uniform(0.12, 0.25)),
            shadow=0.5,
            exposure=0.62,
            tint=(1.15, 0.95, 0.85),
            treeline=(40, 40, 46),
        )
    raise ValueError(f"unknown lighting {name!r}")


def _centreline(rng, length_m: float, **profile) -> Centreline:
    k = smooth_curvature_profile(rng, length_m, DS, **profile)
    return Centreline.from_curvature(k, DS, heading0=float(rng.uniform(-math.pi, math.pi)))


def _rgb(values) -> tuple[int, int, int]:
    """Three numbers as an 8-bit colour (each truncated to an int)."""
    r, g, b = (int(c) for c in values)
    return r, g, b


def _plants(rng, length_m, d_lo, d_hi, spacing, tree_share=0.5, start=0.0) -> list[Thing]:
    """Trees and bushes at random gaps (exponential around `spacing`) with d in [d_lo, d_hi]."""
    out, s = [], start + float(rng.uniform(0, spacing))
    while s < length_m:
        d = float(rng.uniform(d_lo, d_hi))
        green = np.array([62, 104, 48]) * rng.uniform(0.7, 1.2, 3) * rng.uniform(0.8, 1.15)
        color = _rgb(np.clip(green, 0, 255))
        if rng.random() < tree_share:
            r = float(rng.uniform(1.3, 3.0))
            out.append(Thing("tree", s, d, (r, r, float(rng.uniform(4.5, 9.0))), color))
        else:
            r = float(rng.uniform(0.5, 1.3))
            out.append(Thing("bush", s, d, (r, r, float(rng.uniform(0.7, 1.6)) * r), color))
        s += float(rng.exponential(spacing)) + 1.0
    return out


def _car(rng, s, d, speed=0.0, kind=None, wobble=0.0) -> Thing:
    kind = kind or ("van" if rng.random() < 0.15 else "car")
    color = CAR_COLORS[int(rng.integers(len(CAR_COLORS)))]
    if kind == "van":
        size = (float(rng.uniform(4.8, 5.6)), 2.0, float(rng.uniform(2.1, 2.5)))
    else:
        size = (
            float(rng.uniform(4.0, 4.8)),
            float(rng.uniform(1.7, 1.85)),
            float(rng.uniform(1.4, 1.55)),
        )
    return Thing(
        kind, s, d, size, color, speed=speed, wobble_m=wobble, phase=float(rng.uniform(0, 6.3))
    )


def _parked_row(rng, length_m, d, density, start=30.0) -> list[Thing]:
    """Parked cars nose to tail in clusters along d (occupying each 6.5 m slot with `density`)."""
    out, s = [], start
    while s < length_m:
        if rng.random() < density:
            out.append(
                _car(rng, s + float(rng.uniform(-0.3, 0.3)), d + float(rng.uniform(-0.1, 0.1)))
            )
        s += 6.5
    return out


def _construction(rng, s, d) -> Thing:
    return Thing(
        "construction", s, d, (4.6, 2.4, 3.2), (230, 170, 20), yaw=float(rng.uniform(-0.3, 0.3))
    )


def _oncoming(rng, length_m, d, gap, speed) -> list[Thing]:
    out, s = [], float(rng.uniform(0, gap))
    # Spread over twice the road so that cars keep coming for as long as the drive lasts.
    while s < 2 * length_m:
        out.append(_car(rng, s, d, speed=-speed * float(rng.uniform(0.9, 1.1))))
        s += float(rng.exponential(gap)) + 20.0
    return out


def _crosswalks(rng, length_m, spacing, first=(80.0, 200.0)) -> np.ndarray:
    """Crosswalk positions: the first within `first` metres (so short drives meet one), then ~spacing."""
    s, out = float(rng.uniform(*first)), []
    while s < length_m:
        out.append(s)
        s += float(rng.uniform(0.6, 1.4)) * spacing
    return np.array(out)


def _lead_car(rng, speed, gap=(25.0, 45.0)) -> Thing:
    return _car(rng, float(rng.uniform(*gap)), 0.0, speed=speed, wobble=float(rng.uniform(2, 6)))


# ----- the scenarios ---------------------------------------------------------------------------------


def _marked_lanes_cars_crosswalk(rng, length_m):
    speed = 11.0
    centre = Marking(1.75, str(rng.choice(["dashed", "double"])), YELLOW)
    style = RoadStyle(
        lane_width=3.5,
        lanes_left=1,
        markings=(
            Marking(-1.75 + 0.1, "solid", WHITE),
            centre,
            Marking(5.25 - 0.1, "solid", WHITE),
        ),
        shoulder_m=0.4,
        edge="curb",
        edge_width_m=0.25,
        sidewalk_m=2.0,
    )
    statics = _plants(rng, length_m, style.right_edge - 4.0, style.right_edge - 2.6, 14.0)
    statics += _plants(rng, length_m, style.left_edge + 2.6, style.left_edge + 4.0, 14.0)
    statics += _parked_row(rng, length_m, style.left_edge + 4.5 + 1.0, 0.25)  # off-street lot
    traffic = [_lead_car(rng, speed)] + _oncoming(rng, length_m, 3.5, 70.0, 11.0)
    return dict(
        centreline=_centreline(rng, length_m, radius_range=(70.0, 800.0)),
        style=style,
        lighting=lighting(rng),
        statics=statics,
        traffic=traffic,
        crosswalks=_crosswalks(rng, length_m, 160.0, first=(70.0, 120.0)),
        speed_mps=speed,
    )


def _no_markings_parked_cars(rng, length_m):
    """A residential street: 3.4 m lanes, a 2.4 m parking strip each side, no paint at all."""
    speed = 9.0
    style = RoadStyle(
        lane_width=3.4,
        lanes_left=1,
        markings=(),
        shoulder_m=2.4,  # the parking strip: asphalt like the lanes
        edge=str(rng.choice(["curb", "gravel"])),
        edge_width_m=0.3,
        sidewalk_m=1.8,
        asphalt=(98, 96, 94),
    )
    re, le = style.right_edge, style.left_edge
    statics = _parked_row(rng, length_m, re + 1.1, float(rng.uniform(0.6, 0.85)), start=15.0)
    statics += _parked_row(rng, length_m, le - 1.1, float(rng.uniform(0.3, 0.7)), start=15.0)
    statics += _plants(rng, length_m, re - 4.5, re - 2.4, 12.0, tree_share=0.7)
    statics += _plants(rng, length_m, le + 2.4, le + 4.5, 12.0, tree_share=0.7)
    return dict(
        centreline=_centreline(rng, length_m, radius_range=(60.0, 600.0)),
        style=style,
        lighting=lighting(rng),
        statics=statics,
        traffic=_oncoming(rng, length_m, 3.4, 250.0, 9.0),
        speed_mps=speed,
    )


def _grass_edge(rng, length_m):
    speed = 10.0
    terrain = _rgb(np.array([86, 122, 58]) * rng.uniform(0.8, 1.15, 3))
    style = RoadStyle(
        lane_width=3.1,
        lanes_left=1,
        markings=(),
        shoulder_m=0.15,
        edge="grass",
        edge_width_m=0.5,
        terrain=terrain,
        asphalt=(84, 84, 88),
        wear=0.9,
    )
    re, le = style.right_edge, style.left_edge
    statics = _plants(rng, length_m, re - 3.5, re - 1.0, 9.0, tree_share=0.3)
    statics += _plants(rng, length_m, le + 1.0, le + 3.5, 9.0, tree_share=0.3)
    return dict(
        centreline=_centreline(rng, length_m, radius_range=(50.0, 500.0), sharp_share=0.4),
        style=style,
        lighting=lighting(rng),
        statics=statics,
        traffic=_oncoming(rng, length_m, 3.1, 300.0, 10.0),
        speed_mps=speed,
    )


def _highway_traffic(rng, length_m):
    speed = 25.0
    w = 3.7
    style = RoadStyle(
        lane_width=w,
        lanes_right=1,
        lanes_left=1,
        oncoming_left=False,
        markings=(
            Marking(-1.5 * w, "solid", WHITE, 0.2),
            Marking(-0.5 * w, "dashed", WHITE, 0.15, 3.0, 9.0),
            Marking(0.5 * w, "dashed", WHITE, 0.15, 3.0, 9.0),
            Marking(1.5 * w, "solid", YELLOW, 0.2),
        ),
        shoulder_m=2.5,
        edge="gravel",
        edge_width_m=1.2,
        terrain=(104, 118, 70),
    )
    re, le = style.right_edge, style.left_edge
    statics = _plants(rng, length_m, re - 25.0, re - 6.0, 25.0, tree_share=0.6)
    statics += _plants(rng, length_m, le + 6.0, le + 25.0, 25.0, tree_share=0.6)
    traffic = [_lead_car(rng, speed, gap=(40.0, 70.0))]
    for lane, lane_speed in (
        (-w, speed * float(rng.uniform(0.8, 0.92))),
        (w, speed * float(rng.uniform(1.08, 1.2))),
    ):
        # Cars in one lane share a speed, so they never drive through each other.
        s = float(rng.uniform(-200, 0))
        end = length_m * lane_speed / speed + 400
        while s < end:
            traffic.append(_car(rng, s, lane, speed=lane_speed))
            s += float(rng.exponential(90.0)) + 25.0
    return dict(
        centreline=_centreline(
            rng, length_m, radius_range=(400.0, 2000.0), segment_m=(150, 500), ramp_m=(60, 150)
        ),
        style=style,
        lighting=lighting(rng),
        statics=statics,
        traffic=traffic,
        speed_mps=speed,
    )


def _construction_roadside(rng, length_m):
    """A grass-edge road or a parked-car street with construction vehicles standing at the edge."""
    street = rng.random() >= 0.5
    kw = _no_markings_parked_cars(rng, length_m) if street else _grass_edge(rng, length_m)
    st = kw["style"]
    s, sites = 60.0, []
    while s < length_m:
        if street:  # in the parking strip, where the parked cars leave it room
            d = st.right_edge + 1.4 if rng.random() < 0.7 else st.left_edge - 1.4
        else:  # on the grass beside the asphalt
            d = st.right_edge - 1.6 if rng.random() < 0.7 else st.left_edge + 1.6
        sites.append((s, d))
        s += float(rng.uniform(120, 260))
    keep = [
        t for t in kw["statics"]
        if not any(abs(t.s - s0) < 7.0 and abs(t.d - d0) < 2.5 for s0, d0 in sites)
    ]  # fmt: skip
    kw["statics"] = keep + [_construction(rng, s0, d0) for s0, d0 in sites]
    return kw


def _mixed_random(rng, length_m):
    """Everything drawn from the seed: lanes, markings, edge, objects, light."""
    speed = float(rng.uniform(9.0, 16.0))
    w = float(rng.uniform(3.0, 3.8))
    lanes_left = int(rng.integers(0, 3))
    lanes_right = int(rng.integers(0, 2)) if lanes_left < 2 else 0
    oncoming = bool(rng.random() < 0.6) and lanes_left > 0
    edge = str(rng.choice(["curb", "gravel", "grass"]))
    marking_kind = str(rng.choice(["none", "center", "full", "full"]))
    if marking_kind == "none":
        # Without paint a driver keeps right: the middle of three lanes would look like the right
        # of three, and the label would contradict the image. Same road width.
        lanes_left, lanes_right = lanes_left + lanes_right, 0
    markings: list[Marking] = []
    right_line, left_line = -w / 2 - lanes_right * w, w / 2 + lanes_left * w
    color_center = YELLOW if rng.random() < 0.6 else WHITE
    if marking_kind in ("center", "full"):
        for k in range(-lanes_right, lanes_left):
            dk = (k + 0.5) * w
            if oncoming and k == 0:
                markings.append(
                    Marking(dk, str(rng.choice(["dashed", "double", "solid"])), color_center)
                )
            else:
                markings.append(Marking(dk, "dashed", WHITE))
    if marking_kind == "full":
        markings += [
            Marking(right_line + 0.1, "solid", WHITE),
            Marking(left_line - 0.1, "solid", WHITE),
        ]
    style = RoadStyle(
        lane_width=w,
        lanes_right=lanes_right,
        lanes_left=lanes_left,
        oncoming_left=oncoming,
        markings=tuple(markings),
        shoulder_m=float(rng.uniform(0.1, 1.0)),
        edge=edge,
        edge_width_m={"curb": 0.25, "gravel": float(rng.uniform(0.5, 1.5)), "grass": 0.5}[edge],
        sidewalk_m=float(rng.uniform(1.0, 2.5)) if edge == "curb" else 0.0,
        asphalt=_rgb(np.full(3, rng.uniform(70, 115)) + rng.uniform(-4, 4, 3)),
        terrain=_rgb(np.array([86, 122, 58]) * rng.uniform(0.7, 1.25, 3)),
        wear=float(rng.uniform(0.1, 1.0)),
    )
    re, le = style.right_edge, style.left_edge
    outer = style.edge_width_m + style.sidewalk_m
    statics = _plants(
        rng,
        length_m,
        re - outer - 4,
        re - outer - 1,
        float(rng.uniform(7, 30)),
        float(rng.uniform(0.2, 0.8)),
    )
    statics += _plants(
        rng,
        length_m,
        le + outer + 1,
        le + outer + 4,
        float(rng.uniform(7, 30)),
        float(rng.uniform(0.2, 0.8)),
    )
    if rng.random() < 0.5:
        statics += _parked_row(
            rng, length_m, re + 1.0 if w > 4.2 else re - outer - 1.2, float(rng.uniform(0.1, 0.5))
        )
    s = float(rng.uniform(100, 300))
    while s < length_m:
        statics.append(_construction(rng, s, re - outer - 1.8))
        s += float(rng.uniform(300, 900))
    traffic = [_lead_car(rng, speed)] if rng.random() < 0.6 else []
    if oncoming:
        traffic += _oncoming(rng, length_m, w, float(rng.uniform(60, 250)), speed)
    return dict(
        centreline=_centreline(rng, length_m, radius_range=(float(rng.uniform(50, 120)), 1200.0)),
        style=style,
        lighting=lighting(rng),
        statics=statics,
        traffic=traffic,
        crosswalks=_crosswalks(rng, length_m, float(rng.uniform(150, 500)))
        if rng.random() < 0.4
        else np.zeros(0),
        speed_mps=speed,
    )


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario(
            "marked-lanes-cars-crosswalk",
            "Paper Fig. 4 top: two-way street, edge lines and a yellow centre line, a car ahead, "
            "oncoming cars, crosswalks, curbs and sidewalks, trees",
            _marked_lanes_cars_crosswalk,
        ),
        Scenario(
            "no-markings-parked-cars",
            "Paper Fig. 4 middle: wide residential street without markings; parked cars line the "
            "edges and are what marks them",
            _no_markings_parked_cars,
        ),
        Scenario(
            "grass-edge",
            "Paper Fig. 4 bottom: narrow rural road, no markings, grass right at the asphalt, bushes "
            "and trees, sharper curves",
            _grass_edge,
        ),
        Scenario(
            "highway-traffic",
            "Three-lane divided highway at 25 m/s, dashed lane lines, gravel shoulders, traffic in "
            "the neighbouring lanes and a car ahead",
            _highway_traffic,
        ),
        Scenario(
            "construction-roadside",
            "An atypical vehicle: construction vehicles parked beside an unmarked road",
            _construction_roadside,
        ),
        Scenario(
            "mixed-random",
            "Everything drawn from the seed: 1-3 lanes, any markings or none, curb/gravel/grass, "
            "parked cars, construction vehicles, traffic, crosswalks, any light",
            _mixed_random,
        ),
    ]
}


def make_world(name: str, seed: int = 0, length_m: float = 2000.0) -> World:
    """The world of scenario `name` for a seed, with a road `length_m` metres long."""
    if name not in SCENARIOS:
        known = ", ".join(SCENARIOS)
        raise PilotNetError(f"unknown scenario {name!r}; known: {known}")
    rng = np.random.default_rng([seed, _stable_hash(name)])
    kw = SCENARIOS[name].build(rng, float(length_m))
    return World(scenario=name, seed=seed, texture_seed=int(rng.integers(2**31)), **kw)


def _stable_hash(text: str) -> int:
    """A hash of a name that is the same in every Python process (unlike hash())."""
    return int.from_bytes(text.encode()[:16].ljust(16, b"\0"), "little") % (2**31)
