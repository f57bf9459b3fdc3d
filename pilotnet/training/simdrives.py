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
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from pilotnet.model.preprocess import Roi, to_network_input
from pilotnet.model.steering import model_input
from pilotnet.training.augment import AugmentRange, corrected_steering
from pilotnet.training.evaluate import INTERVENTION_DISTANCE_M, ClosedLoopResult, autonomy
from pilotnet.training.samples import VIEW_RECORDED, VIEW_SHIFTED, SampleSet, curve_weights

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
    import cv2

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
            if jpeg_quality:
                ok, buf = cv2.imencode(
                    ".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
                )
                img = np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR))[..., ::-1]
            frames.append(img)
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
    """One closed-loop drive: per control step the offset (m, left +) and the model's steering."""

    offsets: list[float]
    steering: list[float]
    interventions: int
    elapsed_s: float
    distance_m: float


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
    offsets, steering = [], []
    while not sim.done and sim.distance < distance_m - 1e-9:
        assert step.frame is not None  # the simulation renders
        kappa = float(model(model_input(model, step.frame, roi).to(device))[0, 0])  # 1/m, left +
        steering.append(kappa)
        step = sim.step(kappa)
        offsets.append(step.lateral_offset_m)
        if abs(step.lateral_offset_m) > INTERVENTION_DISTANCE_M:
            step = sim.intervene()
    return DriveLog(offsets, steering, sim.interventions, sim.t, sim.distance)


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
    )
