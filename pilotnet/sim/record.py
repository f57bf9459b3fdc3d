"""Drives by the simulated driver, as frames in memory or as an MCAP recording with ground truth.

`drive()` yields one DriveFrame per camera frame; `record()` writes them with the project's
RecordingWriter: the camera (JPEG), the steering (1/r of the path driven over the next frame
interval, 1/m, positive left), the label image (PNG, mono8 class ids) on /camera/labels, the lateral
offset and heading error on /sim/state, and metadata with the ROI, the calibration, the steering
convention, the label classes and the world's description.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pilotnet.errors import PilotNetError
from pilotnet.sim import labels as label_classes
from pilotnet.sim.camera import Camera
from pilotnet.sim.driver import Driver, DriverParams
from pilotnet.sim.scenarios import make_world
from pilotnet.sim.simulation import END_MARGIN_M, START_S, Simulation
from pilotnet.sim.world import World

STATE_TOPIC = "/sim/state"
# The longest drive and highest frame rate `record` accepts: the road it builds grows with the
# drive's length and the frames with both, so a mistyped 1e12 s would run for ever.
MAX_SECONDS = 3600.0
MAX_FPS = 120.0
STEERING_CONVENTION = (
    "inverse turning radius 1/r in 1/m of the path driven; positive = left turn (counter-clockwise)"
)


@dataclass
class DriveFrame:
    """One frame of a drive: the image, its ground truth, and the steering the driver applied."""

    index: int
    t: float  # seconds from the start
    image: np.ndarray  # uint8 (H, W, 3) RGB
    labels: np.ndarray | None  # uint8 (H, W) class ids
    steering: float  # 1/m, left positive: the curvature driven from this frame to the next
    s: float  # metres along the lane centre
    lateral_offset_m: float  # left positive
    heading_error_rad: float  # left positive
    road_curvature: float  # 1/m of the lane centre at s


def road_length_for(world_speed: float, seconds: float) -> float:
    """Road length that a drive of `seconds` needs, with the start and end margins."""
    return START_S + world_speed * seconds * 1.05 + END_MARGIN_M + 50.0


def drive(
    world: World,
    seconds: float,
    fps: float = 20.0,
    camera: Camera | None = None,
    seed: int = 0,
    labels: bool = True,
    driver: DriverParams | None = None,
) -> Iterator[DriveFrame]:
    """The simulated person drives `world` for `seconds` (or until the road ends)."""
    sim = Simulation(world, camera, fps=fps, labels=labels)
    person = Driver(world, sim.dt, driver, seed=seed)
    step = sim.reset()
    n = int(round(seconds * fps))
    for k in range(n):
        if sim.done:
            break
        kappa = person.steer(sim.pose, sim.s, sim.speed)
        assert step.frame is not None  # the simulation renders every step unless told not to
        yield DriveFrame(
            index=k,
            t=step.t,
            image=step.frame,
            labels=step.labels,
            steering=kappa,
            s=step.s,
            lateral_offset_m=step.lateral_offset_m,
            heading_error_rad=step.heading_error_rad,
            road_curvature=step.road_curvature,
        )
        step = sim.step(kappa)


def recording_metadata(world: World, camera: Camera, fps: float, seconds: float, seed: int) -> dict:
    """What a road-world recording says about itself (merged into the 'pilotnet' metadata)."""
    return {
        "generator": "pilotnet sim record",
        "scenario": world.scenario,
        "seed": seed,
        "fps": fps,
        "seconds": seconds,
        "steering_convention": STEERING_CONVENTION,
        "lateral_offset_convention": "metres, positive = left of the lane centre",
        "speed_mps": world.speed_mps,
        "camera_mount": camera.calibration(),
        "label_classes": label_classes.metadata(),
        "label_topic_encoding": "PNG mono8, pixel value = class id",
        "world": world.describe(),
        "state_topic": STATE_TOPIC,
    }


def record(
    scenario: str,
    seconds: float,
    seed: int,
    out: str | os.PathLike,
    fps: float = 20.0,
    overwrite: bool = False,
    camera: Camera | None = None,
    jpeg_quality: int = 90,
    progress: bool = False,
) -> Path:
    """Generate a drive and write it to `out` (MCAP, atomically); returns the path."""
    from pilotnet.logs.vehicle import CameraCalibration, Vehicle
    from pilotnet.logs.writer import RecordingWriter

    out = Path(out)
    if not (0 < seconds <= MAX_SECONDS and 0 < fps <= MAX_FPS):
        raise PilotNetError(
            f"{out}: seconds must be in (0, {MAX_SECONDS:g}] and fps in (0, {MAX_FPS:g}], "
            f"not {seconds!r} and {fps!r}"
        )
    camera = camera or Camera()
    probe = make_world(scenario, seed, 10.0)  # the scenario's speed decides the road length
    world = make_world(scenario, seed, road_length_for(probe.speed_mps, seconds))
    calib = CameraCalibration(
        camera.width, camera.height, tuple(float(x) for x in camera.K.ravel())
    )
    meta = recording_metadata(world, camera, fps, seconds, seed)
    frames = drive(world, seconds, fps, camera, seed=seed)
    total = int(round(seconds * fps))
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=total, desc=f"sim {scenario}", unit="frame")
    with RecordingWriter(
        out,
        overwrite=overwrite,
        metadata=meta,
        roi=camera.default_roi(),
        vehicle=Vehicle(name="road-world car (kinematic point at the camera)", assumed=True),
        calibration=calib,
        source=f"pilotnet road world: scenario {scenario}, seed {seed}",
        jpeg_quality=jpeg_quality,
    ) as w:
        for f in frames:
            t_ns = int(round(f.t * 1e9))
            w.add_frame(t_ns, f.image, steering=f.steering, speed=world.speed_mps, labels=f.labels)
            w.add_json(
                STATE_TOPIC,
                t_ns,
                {
                    "s_m": f.s,
                    "lateral_offset_m": f.lateral_offset_m,
                    "heading_error_rad": f.heading_error_rad,
                    "road_curvature": f.road_curvature,
                },
            )
    return out
