"""A live drive written as it goes to a Foxglove-ready MCAP: the camera, the steering the wheels
held, the network's output and its mask (the topics of an analysed log, `app.export`), the car's
state; in a thread of its own, so the control loop only hands each step over.

The file is written under a temporary name in the server's record folder and linked to its name
when the recording stops (`pilotnet.logs.writer.RecordingWriter`); a name already taken gets a
number, so nothing is ever replaced.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from app.export import MASK_TOPIC, PREDICTED_TOPIC
from pilotnet.errors import PilotNetError
from pilotnet.model.roi import Roi
from pilotnet.training.live import ControlStep, LiveDrive

STATE_TOPIC = "/sim/state"  # as `pilotnet sim record` writes it
# Steps waiting for the writer: when it falls this far behind, the control loop waits for it
# (a recording drops no step), and memory stays bounded (a 640x360 frame is 0.7 MB).
QUEUE_STEPS = 64


def drive_name(scenario: str, seed: int, folder: Path, when: float | None = None) -> Path:
    """`drive_<scenario>_seed<seed>_<UTC time>.mcap` in `folder`, numbered when taken."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(time.time() if when is None else when))
    stem = f"drive_{scenario}_seed{seed}_{stamp}"
    path, n = folder / f"{stem}.mcap", 2
    while path.exists():
        path, n = folder / f"{stem}_{n}.mcap", n + 1
    return path


class DriveRecorder:
    """Writes the steps of one live drive until `stop`; `error` says why it failed, if it did."""

    def __init__(self, drive: LiveDrive, folder: Path, roi: Roi, method: str):
        from pilotnet.logs.vehicle import CameraCalibration, Vehicle
        from pilotnet.logs.writer import RecordingWriter
        from pilotnet.sim.record import recording_metadata

        if not folder.is_dir():
            raise PilotNetError(f"{folder}: the record folder does not exist")
        setup, cam = drive.setup, drive.camera
        self.path = drive_name(setup.scenario, setup.seed, folder)
        meta = recording_metadata(drive.world, cam, setup.rate_hz, 0.0, setup.seed)
        meta.pop("seconds")  # not known until the recording stops: the frames say it
        meta["generator"] = "pilotnet serve: live drive"
        self.writer = RecordingWriter(
            self.path,
            metadata=meta,
            roi=roi,
            vehicle=Vehicle(name="road-world car (kinematic point at the camera)", assumed=True),
            calibration=CameraCalibration(
                cam.width, cam.height, tuple(float(x) for x in cam.K.ravel())
            ),
            source=f"pilotnet live drive: scenario {setup.scenario}, seed {setup.seed}",
        )
        self.method = method
        self.speed = float(drive.sim.speed)
        self.steps = 0
        self.error: str | None = None
        self._t0: float | None = None
        self._queue: queue.Queue = queue.Queue(QUEUE_STEPS)
        self._thread = threading.Thread(target=self._run, name="drive-record", daemon=True)
        self._thread.start()

    def add(self, step: ControlStep, mask: np.ndarray) -> None:
        """Queue one step (blocks while the writer is QUEUE_STEPS behind)."""
        if self.error is None:
            self._queue.put((step, mask))

    def stop(self) -> Path | None:
        """Write what is queued, close the file and return its path (None if it failed)."""
        self._queue.put(None)
        self._thread.join()
        if self.error is not None:
            return None
        try:
            self.writer.add_metadata(
                "pilotnet_analysis", {"method": self.method, "frames": str(self.steps)}
            )
            return self.writer.close()
        except Exception as e:  # the writer has dropped its temporary file
            self.error = f"{type(e).__name__}: {e}"
            return None

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if self.error is not None:
                continue  # drain: the control loop must never block on a dead writer
            try:
                self._write(*item)
            except Exception as e:
                traceback.print_exc()
                self.error = f"{type(e).__name__}: {e}"
                self.writer.abort()

    def _write(self, step: ControlStep, mask: np.ndarray) -> None:
        if self._t0 is None:
            self._t0 = step.t
        t = int(round((step.t - self._t0) * 1e9))
        w = self.writer
        w.add_frame(t, step.frame, steering=step.applied, speed=self.speed)
        w.add_json(
            PREDICTED_TOPIC,
            t,
            {
                "inverse_turning_radius": step.network,
                "unit": "1/m, positive left",
                "method": self.method,
            },
        )
        w.add_image(MASK_TOPIC, t, mask, format="png")
        w.add_json(
            STATE_TOPIC,
            t,
            {
                "s_m": step.s,
                "lateral_offset_m": step.lateral_offset_m,
                "heading_error_rad": step.heading_error_rad,
                "road_curvature": step.road_curvature,
                "human_steering": step.human,
                "intervention": step.intervened,
            },
        )
        self.steps += 1
