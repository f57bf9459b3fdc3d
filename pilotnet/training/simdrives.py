"""Training samples and closed-loop drives in the road world (`pilotnet.sim`), rendered exactly.

Samples: the car drives along the lane centre of a world with a slow human-like wander (a smooth
random offset of a few decimetres and the heading that goes with it). At 10 fps, the view from the
driven pose is rendered, plus `shifted_views` views from poses displaced by a random lateral shift
and yaw; unlike for real logs (`pilotnet.training.augment`), these are rendered from the shifted pose, not
warped. Every view's label is the steering that returns the car to the lane centre in 2 s from
where that view was taken:

    kappa = kappa_road(s) - 6 d / L^2 - 4 psi / L,    L = 2 s * speed,

with d (m) and psi (rad) the camera's offset and heading error from the lane centre, both positive
to the left, and 1/r positive to the left (the project's convention).

Closed loop (`pilotnet.sim.Simulation`): the model steers a kinematic car frame by frame; whenever
the car is more than 1 m from the lane centre after a frame that counts as an intervention and
the car is put back on the centre line, heading along the road. Autonomy = (1 - interventions * 6 s / elapsed s) * 100.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from pilotnet.model.preprocess import Roi, to_network_input
from pilotnet.model.steering import model_input
from pilotnet.training.augment import AugmentRange, corrected_steering
from pilotnet.training.evaluate import INTERVENTION_DISTANCE_M, ClosedLoopResult, autonomy
from pilotnet.training.samples import (
    VIEW_DRIVEN,
    VIEW_RECORDED,
    VIEW_SHIFTED,
    SampleSet,
    curve_weights,
)

# The worlds the shipped model learns from: every scenario, in turn.
TRAIN_SCENARIOS = (
    "marked-lanes-cars-crosswalk",
    "no-markings-parked-cars",
    "grass-edge",
    "highway-traffic",
    "construction-roadside",
    "mixed-random",
)
EVAL_SEED_OFFSET = 1000  # closed-loop and test worlds use seeds >= 1000, never used in training
START_S = 15.0  # metres into the road where a drive starts (room for the look-back of the renderer)
END_MARGIN_M = 60.0  # stop this far before the road ends (the renderer looks 250 m ahead, hazed)


def lane_label(
    kappa_road: float, offset_left_m: float, heading_left_rad: float, speed_mps: float
) -> float:
    """The 2 s return label (1/m, left +) for a camera offset left by d with heading error psi (left +)."""
    return float(
        corrected_steering(
            kappa_road, -offset_left_m, -heading_left_rad, speed_mps, right_positive=False
        )
    )


@dataclass(frozen=True)
class Wander:
    """A driver's slow drift about the lane centre: smooth noise of this size and wavelength."""

    amplitude_m: float = 0.25
    wavelength_m: float = 120.0

    def offsets(self, rng: np.random.Generator, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(offset m left, heading rad left) along arc lengths s: a sum of three random sinusoids."""
        d, dd = np.zeros_like(s), np.zeros_like(s)
        for k in (1.0, 1.7, 2.9):
            w = 2 * math.pi * k / self.wavelength_m
            a, ph = self.amplitude_m / k * rng.uniform(0.5, 1.0), rng.uniform(0, 2 * math.pi)
            d += a * np.sin(w * s + ph)
            dd += a * w * np.cos(w * s + ph)
        return d, np.arctan(dd)


def sample_positions(world, fps: float = 10.0, max_frames: int | None = None) -> np.ndarray:
    """Arc lengths (m) of the frames a drive at `fps` takes; at most `max_frames`, spread evenly
    over the whole drive.

    Spreading matters: roads start straight, so the first 100 frames at 10 fps hold almost no
    curve, and a model trained on them steers curves badly in closed loop.
    """
    s = np.arange(START_S, world.length - END_MARGIN_M, float(world.speed_mps) / fps)
    if max_frames is not None and len(s) > max_frames:
        s = s[np.linspace(0, len(s) - 1, max_frames).round().astype(np.int64)]
    return s


def world_samples(
    world,
    camera,
    roi: Roi,
    seed: int,
    fps: float = 10.0,
    shifted_views: int = 2,
    augment: AugmentRange | None = None,
    wander: Wander | None = None,
    max_frames: int | None = None,
    group: int = 0,
    jpeg_quality: int | None = 90,
    noise: bool = True,
) -> SampleSet:
    """Samples from one drive through `world` (see the module docstring), rendered by `camera`.

    `max_frames` caps the frames, spread over the drive (`sample_positions`); `jpeg_quality`
    passes each view through JPEG as recordings store them (None: not); `noise` is the
    renderer's sensor noise.
    """
    from pilotnet.sim.render import Renderer

    aug = augment or AugmentRange()
    rng = np.random.default_rng([seed, 0xD17E])
    renderer = Renderer(world, camera, noise=noise)
    v = float(world.speed_mps)
    s = sample_positions(world, fps, max_frames)
    d_w, psi_w = (wander or Wander()).offsets(rng, s)
    inputs, labels, views = [], [], []
    for k, s_k in enumerate(s):
        t = (s_k - START_S) / v
        kappa = float(world.centreline.curvature_at(s_k))
        shifts, yaws = aug.sample(rng, shifted_views)
        poses = [(d_w[k], psi_w[k], VIEW_RECORDED)]
        poses += [
            (d_w[k] - dx, psi_w[k] - dy, VIEW_SHIFTED) for dx, dy in zip(shifts, yaws, strict=True)
        ]
        frames = []
        for d, psi, kind in poses:
            img = renderer.render(world.pose(s_k, d, psi), s_k, t, labels=False).image
            frames.append(jpeg_roi(img, jpeg_quality, roi))
            labels.append(lane_label(kappa, d, psi, v))
            views.append(kind)
        inputs.append(to_network_input(frames, roi).round().clamp(0, 255).to(torch.uint8))
    labels_arr = np.asarray(labels, np.float32)
    n = len(labels_arr)
    return SampleSet(
        torch.cat(inputs) if inputs else SampleSet.empty().inputs,
        torch.from_numpy(labels_arr),
        torch.from_numpy(curve_weights(labels_arr)) if n else torch.zeros(0),
        np.full(n, group, np.int64),
        [f"{world.scenario}/seed{world.seed}"],
        np.asarray(views, np.int8),
    )


# --- closed loop -------------------------------------------------------------------------------


@dataclass
class DriveLog:
    """One closed-loop drive: per control step the offset (m, left +) and the model's steering;
    `events` says where each intervention happened (`intervention_event`)."""

    offsets: list[float]
    steering: list[float]
    interventions: int
    elapsed_s: float
    distance_m: float
    events: list[dict] = field(default_factory=list)


def intervention_event(step, steering: float) -> dict:
    """Where an intervention happened: the state of the step that went more than 1 m off centre."""
    kappa = float(step.road_curvature)
    return {
        "s_m": round(float(step.s), 1),  # metres along the lane centre of the road
        "t_s": round(float(step.t), 2),
        "offset_m": round(float(step.lateral_offset_m), 3),  # left +
        "heading_error_deg": round(math.degrees(float(step.heading_error_rad)), 2),
        "curvature": round(kappa, 5),  # 1/m of the road there, left +
        "radius_m": round(1.0 / abs(kappa)) if abs(kappa) > 1e-6 else None,
        "steering": round(float(steering), 5),  # the model's last 1/m
    }


@torch.no_grad()
def drive_world(
    model: nn.Module,
    world,
    camera,
    roi: Roi,
    distance_m: float,
    fps: float = 10.0,
    substeps: int = 4,
) -> DriveLog:
    """Let the model steer through `world` (`pilotnet.sim.Simulation`) for up to distance_m; every
    frame more than 1 m off the lane centre is an intervention that puts the car back on it."""
    from pilotnet.sim.simulation import Simulation

    sim = Simulation(world, camera, fps=fps, substeps=substeps)
    step = sim.reset()
    device = next(model.parameters()).device
    offsets, steering, events = [], [], []
    while not sim.done and sim.distance < distance_m - 1e-9:
        assert step.frame is not None  # the simulation renders
        kappa = float(model(model_input(model, step.frame, roi).to(device))[0, 0])  # 1/m, left +
        steering.append(kappa)
        step = sim.step(kappa)
        offsets.append(step.lateral_offset_m)
        if abs(step.lateral_offset_m) > INTERVENTION_DISTANCE_M:
            events.append(intervention_event(step, kappa))
            step = sim.intervene()
    return DriveLog(offsets, steering, sim.interventions, sim.t, sim.distance, events)


@torch.no_grad()
def offset_response(
    model: nn.Module, world, camera, roi: Roi, offset_m: float = 0.8, places: int = 9
) -> dict:
    """How the model's steering answers a lateral offset on this road, beside the driver's.

    At `places` places spread over the road the car is put `offset_m` left and right of the
    lane centre, heading along the road; the slope of the model's steering between the two
    views (1/m of curvature per m of offset, left +) is compared with the 2 s return label's,
    -6 / L^2. A model that keeps the lane steers back with about the label's slope; near 0 or
    positive, nothing pulls it back and small errors add up to an intervention.
    """
    from pilotnet.sim.render import Renderer

    renderer = Renderer(world, camera)
    device = next(model.parameters()).device
    slopes = []
    for s_k in np.linspace(START_S + 30.0, world.length - END_MARGIN_M - 10.0, places).tolist():
        views = [
            renderer.render(world.pose(s_k, d, 0.0), s_k, labels=False).image
            for d in (-offset_m, offset_m)
        ]
        at_right, at_left = model(model_input(model, views, roi).to(device))[:, 0].tolist()
        slopes.append((at_left - at_right) / (2 * offset_m))
    # The label is linear in the offset: its slope is the same at every place, whatever the curve.
    v = float(world.speed_mps)
    label = (lane_label(0.0, offset_m, 0.0, v) - lane_label(0.0, -offset_m, 0.0, v)) / (
        2 * offset_m
    )
    return {"offset_response": float(np.median(slopes)), "label_response": label}


def closed_loop(
    model: nn.Module,
    km: float = 10.0,
    seed: int = EVAL_SEED_OFFSET,
    scenarios: Sequence[str] = TRAIN_SCENARIOS,
    road_m: float = 2000.0,
    camera=None,
    roi: Roi | None = None,
    fps: float = 10.0,
    progress: bool = True,
) -> ClosedLoopResult:
    """Drive unseen worlds (seeds from `seed`, scenarios in turn) until `km` are covered."""
    from pilotnet.sim.camera import Camera
    from pilotnet.sim.scenarios import make_world

    camera = camera or Camera()
    roi = roi or getattr(model, "roi", None) or camera.default_roi()
    model.eval()
    total_m, elapsed, interventions = 0.0, 0.0, 0
    offsets: list[float] = []
    seeds, names, per_road = [], [], []
    bar = tqdm(total=round(km * 1000), disable=not progress, desc="closed loop", unit="m")
    k = 0
    while total_m < km * 1000 - 1e-6:
        name = scenarios[k % len(scenarios)]
        world = make_world(name, seed + k, road_m)
        log = drive_world(model, world, camera, roi, km * 1000 - total_m, fps)
        total_m += log.distance_m
        elapsed += log.elapsed_s
        interventions += log.interventions
        offsets += log.offsets
        seeds.append(seed + k)
        names.append(name)
        per_road.append(
            {
                "scenario": name,
                "seed": seed + k,
                "km": log.distance_m / 1000,
                "interventions": log.interventions,
                "elapsed_s": log.elapsed_s,
                **road_layout(world),
                "events": log.events,
            }
        )
        bar.update(round(log.distance_m))
        bar.set_postfix(interventions=interventions)
        k += 1
    bar.close()
    off = np.abs(np.asarray(offsets))
    return ClosedLoopResult(
        km=total_m / 1000,
        elapsed_s=elapsed,
        interventions=interventions,
        autonomy=autonomy(interventions, elapsed),
        mean_abs_offset_m=float(off.mean()) if len(off) else math.nan,
        max_abs_offset_m=float(off.max()) if len(off) else math.nan,
        roads=len(seeds),
        seeds=seeds,
        scenarios=names,
        fps=fps,
        per_road=per_road,
        spread=road_spread(per_road) if per_road else None,
    )


# --- DAgger: the states the model drives into, labelled by the driver ----------------------------


def jpeg_rows(height: int, width: int, roi: Roi) -> tuple[int, int]:
    """The rows [top, bottom) of a frame whose JPEG round trip decides the ROI's pixels exactly.

    JPEG codes 16x16 blocks on their own (with 4:2:0 chroma), but the decoder's chroma upsampling
    reads the neighbouring chroma row on each side, so the band is the ROI widened by that row
    and rounded out to the 16-row block grid of the whole frame.
    """
    _, y0, _, y1 = roi.pixels(width, height)
    top = max(0, (y0 // 2 - 1) * 2) // 16 * 16
    bottom = -(-((y1 - 1) // 2 + 2) * 2 // 16) * 16
    return top, min(height, bottom)


def jpeg_roi(img: np.ndarray, quality: int | None, roi: Roi) -> np.ndarray:
    """The frame with the rows the ROI reads passed through JPEG as recordings store frames (None:
    unchanged); the ROI's pixels are those of the whole frame's round trip, bit for bit, at two
    thirds of its cost, and the other rows are left as rendered (the network never reads them)."""
    if not quality:
        return img
    import cv2

    top, bottom = jpeg_rows(img.shape[0], img.shape[1], roi)
    band = np.ascontiguousarray(img[top:bottom, :, ::-1])  # (rows, W, 3) BGR
    ok, buf = cv2.imencode(".jpg", band, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    out = img.copy()
    out[top:bottom] = np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR))[..., ::-1]
    return out


@torch.no_grad()
def driven_samples(
    model: nn.Module,
    world,
    camera,
    roi: Roi,
    every: int = 4,
    fps: float = 10.0,
    group: int = 0,
    jpeg_quality: int | None = 90,
) -> SampleSet:
    """DAgger samples: the model steers through `world` as in closed loop (interventions put it
    back on the centre), and every `every`-th frame it sees is kept with the driver's label
    for the true state there, the 2 s return to the lane centre (`lane_label`)."""
    from pilotnet.sim.simulation import Simulation

    sim = Simulation(world, camera, fps=fps)
    step = sim.reset()
    device = next(model.parameters()).device
    inputs, labels, k = [], [], 0
    while not sim.done:
        assert step.frame is not None  # the simulation renders
        if k % every == 0:
            img = jpeg_roi(step.frame, jpeg_quality, roi)
            inputs.append(to_network_input(img, roi).round().clamp(0, 255).to(torch.uint8))
            labels.append(
                lane_label(
                    step.road_curvature, step.lateral_offset_m, step.heading_error_rad, sim.speed
                )
            )
        kappa = float(model(model_input(model, step.frame, roi).to(device))[0, 0])
        step = sim.step(kappa)
        if abs(step.lateral_offset_m) > INTERVENTION_DISTANCE_M:
            step = sim.intervene()
        k += 1
    arr = np.asarray(labels, np.float32)
    return SampleSet(
        torch.cat(inputs) if inputs else SampleSet.empty().inputs,
        torch.from_numpy(arr),
        torch.from_numpy(curve_weights(arr)) if len(arr) else torch.zeros(0),
        np.full(len(arr), group, np.int64),
        [f"{world.scenario}/seed{world.seed}/driven"],
        np.full(len(arr), VIEW_DRIVEN, np.int8),
    )


# --- closed loop over a random draw of unseen roads --------------------------------------------

RANDOM_SEED_MIN = 10_001  # random draws: seeds above 10,000, never near training (0..) or 1000..
RANDOM_SEED_MAX = 2**31 - 1
RANDOM_ROAD_M = 1100.0  # a road of 1100 m drives 1025 m between the start and end margins


def draw_seeds(n: int, draw_seed: int | None = None) -> tuple[list[int], int]:
    """`n` distinct road seeds drawn at random above 10,000, and the draw's own seed: a fresh one
    from the OS unless given, so that any draw can be repeated by passing it back."""
    import secrets

    if n < 1:
        raise ValueError(f"need at least one road, got {n}")
    if draw_seed is None:
        draw_seed = secrets.randbits(32)
    rng = np.random.default_rng([int(draw_seed), 0x5EED])
    seeds: list[int] = []
    while len(seeds) < n:
        s = int(rng.integers(RANDOM_SEED_MIN, RANDOM_SEED_MAX, endpoint=True))
        if s not in seeds:
            seeds.append(s)
    return seeds, int(draw_seed)


def road_layout(world) -> dict:
    """What the road looks like to the camera: lanes, markings, edge, light."""
    st, light = world.style, world.lighting
    return {
        "lighting": light.name,
        "sun_elevation_deg": round(math.degrees(float(light.sun_elevation)), 1),
        "lanes": f"{st.lanes_right} right, {st.lanes_left} left"
        + (" (oncoming)" if st.oncoming_left and st.lanes_left else ""),
        "markings": len(st.markings),
        "edge": st.edge,
        "lane_width_m": round(float(st.lane_width), 2),
        "speed_mps": round(float(world.speed_mps), 1),
    }


def road_spread(per_road: Sequence[dict]) -> dict:
    """The spread over roads: each road's autonomy, the worst, how many had any intervention, and
    every intervention with its road (scenario, seed, lighting) and where on it."""
    if not per_road:
        raise ValueError("no roads")
    autos = [autonomy(r["interventions"], r["elapsed_s"]) for r in per_road]
    worst = int(np.argmin(autos))
    where = [
        {
            "scenario": r["scenario"],
            "seed": r["seed"],
            "lighting": r.get("lighting"),
            "sun_elevation_deg": r.get("sun_elevation_deg"),
            **e,
        }
        for r in per_road
        for e in r.get("events", [])
    ]
    return {
        "roads": len(per_road),
        "autonomy_per_road": [round(a, 3) for a in autos],
        "worst_autonomy": autos[worst],
        "worst_road": {"scenario": per_road[worst]["scenario"], "seed": per_road[worst]["seed"]},
        "roads_with_interventions": sum(1 for r in per_road if r["interventions"] > 0),
        "roads_below_98": sum(1 for a in autos if a < 98.0),
        "interventions": where,
        "weakest_response": weakest_response(per_road),
    }


def weakest_response(per_road: Sequence[dict], n: int = 5) -> list[dict]:
    """The `n` roads where the model steers back least for a lateral offset (`offset_response`):
    its slope as a share of the label's, lowest first (1: as the driver; 0 or less: no pull)."""
    rows = [
        {
            "scenario": r["scenario"],
            "seed": r["seed"],
            "lighting": r.get("lighting"),
            "markings": r.get("markings"),
            "interventions": r["interventions"],
            "offset_response": r["offset_response"],
            "label_response": r["label_response"],
            "share": r["offset_response"] / r["label_response"],
        }
        for r in per_road
        if "offset_response" in r and r.get("label_response")
    ]
    return sorted(rows, key=lambda r: r["share"])[:n]


_WORKER: dict = {}  # the model a worker process drives with (inherited by fork)


def _road_job(job: tuple[str, int, float, float]) -> tuple[dict, np.ndarray]:
    """Drive one whole road (in a worker process): its per-road entry and its offsets."""
    from pilotnet.sim.camera import Camera
    from pilotnet.sim.scenarios import make_world

    torch.set_num_threads(1)  # one process per core: threads inside would only contend
    model, roi = _WORKER["model"], _WORKER["roi"]
    scenario, seed, road_m, fps = job
    world = make_world(scenario, seed, road_m)
    log = drive_world(model, world, Camera(), roi, math.inf, fps)
    response = offset_response(model, world, Camera(), roi)
    off = np.abs(np.asarray(log.offsets, np.float32))
    entry = {
        "scenario": scenario,
        "seed": seed,
        "km": log.distance_m / 1000,
        "elapsed_s": log.elapsed_s,
        "interventions": log.interventions,
        "autonomy": autonomy(log.interventions, log.elapsed_s) if log.elapsed_s > 0 else math.nan,
        "max_abs_offset_m": float(off.max()) if len(off) else math.nan,
        **road_layout(world),
        **response,
        "events": log.events,
    }
    return entry, off


def _drive_roads(jobs: list[tuple], workers: int, progress: bool):
    """(per-road entry, offsets) of every job, in order; `workers` forked processes."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    bar = tqdm(total=len(jobs), disable=not progress, desc="random roads", unit="road")
    out, hit = [], 0
    if workers > 1 and len(jobs) > 1:
        # fork: the workers inherit the model, whatever its format (TorchScript does not pickle)
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("fork")) as ex:
            results = ex.map(_road_job, jobs)
            for res in results:
                out.append(res)
                hit += res[0]["interventions"]
                bar.update(1)
                bar.set_postfix(interventions=hit)
    else:
        for job in jobs:
            out.append(_road_job(job))
            bar.update(1)
    bar.close()
    return out


def random_roads(
    model: nn.Module,
    roads: int = 50,
    draw_seed: int | None = None,
    scenarios: Sequence[str] = TRAIN_SCENARIOS,
    road_m: float = RANDOM_ROAD_M,
    fps: float = 10.0,
    workers: int = 1,
    progress: bool = True,
    announce=print,
) -> ClosedLoopResult:
    """Drive `roads` unseen roads of random seeds (`draw_seeds`), scenarios in turn, each to its
    end, in `workers` processes; the result's `spread` is `road_spread` of its roads."""
    seeds, used = draw_seeds(roads, draw_seed)
    announce(f"random draw {used} (repeat it with --draw-seed {used}): seeds {seeds}")
    names = [scenarios[k % len(scenarios)] for k in range(roads)]
    draw = {"draw_seed": used, "seed_min": RANDOM_SEED_MIN, "road_m": float(road_m)}
    return named_roads(model, list(zip(names, seeds, strict=True)), road_m, fps, workers,
                       progress, draw)  # fmt: skip


def named_roads(
    model: nn.Module,
    roads: Sequence[tuple[str, int]],
    road_m: float = RANDOM_ROAD_M,
    fps: float = 10.0,
    workers: int = 1,
    progress: bool = True,
    draw: dict | None = None,
) -> ClosedLoopResult:
    """Drive the given (scenario, seed) roads, each to its end, in `workers` processes: a draw's
    roads again (`random_roads`), or the few where a model left the lane, for the next model."""
    model.eval()
    roi = getattr(model, "roi", None)
    if roi is None:
        from pilotnet.sim.camera import Camera

        roi = Camera().default_roi()
    _WORKER.update(model=model, roi=roi)
    jobs = [(n, int(s), float(road_m), float(fps)) for n, s in roads]
    draw = draw or {"road_m": float(road_m)}  # given roads: no draw seed
    try:
        done = _drive_roads(jobs, workers, progress)
    finally:
        _WORKER.clear()
    per_road = [e for e, _ in done]
    off = np.concatenate([o for _, o in done]) if done else np.zeros(0)
    elapsed = sum(e["elapsed_s"] for e in per_road)
    interventions = sum(e["interventions"] for e in per_road)
    return ClosedLoopResult(
        km=sum(e["km"] for e in per_road),
        elapsed_s=elapsed,
        interventions=interventions,
        autonomy=autonomy(interventions, elapsed),
        mean_abs_offset_m=float(off.mean()) if len(off) else math.nan,
        max_abs_offset_m=float(off.max()) if len(off) else math.nan,
        roads=len(jobs),
        seeds=[s for _, s, _, _ in jobs],
        scenarios=[n for n, _, _, _ in jobs],
        fps=fps,
        per_road=per_road,
        draw=draw,
        spread=road_spread(per_road),
    )
