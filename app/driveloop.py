"""One tab's live drive: the control loop in a thread of its own at the drive's fixed rate, and
what the tab's monitor worker shows of it.

Each control step runs the network on the camera frame (with VisualBackProp while recording,
whose mask the recording keeps; a plain forward pass otherwise), steps the car with the network's
steering or the person's, and publishes the frame and the decision as the latest. The monitor's
worker (`app.render`) is woken and analyses and composes the latest step it finds, on its own
time: steps that came meanwhile are never shown, and the control loop never waits for the
screen. Take-over, pushes and light changes are handed to the
control thread as commands and run between two steps, so a step's frame, decision and state
always belong together (a recording writes exactly what was decided on).
"""

from __future__ import annotations

import collections
import itertools
import queue
import threading
import time
import traceback
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import viser

from app import monitor
from app.analysis import Analyzer, FrameAnalysis
from app.driverec import DriveRecorder
from app.geometry import GroundCamera
from app.monitor import FrameInfo
from app.panels import PanelJob, PanelWorker
from app.shared import Shared
from app.state import FrameKey, Rendered, TabState, ViewState
from app.widgets import Widgets
from pilotnet.model.preprocess import crop_resize, roi_to_network_input
from pilotnet.model.roi import Roi
from pilotnet.options import DEFAULT_METHOD, Method
from pilotnet.training.live import Counters, DriveSetup, LiveDrive, Pacer

# Live frames are keyed in the shared caches (shift-test curves) by a negative "recording"
# number of their own, never a catalog index: one per drive of any tab.
_DRIVE_IDS = itertools.count(1)


class Live(NamedTuple):
    """What the control loop last published: a frame, what the network and the wheels did with
    it, and the counters after it."""

    version: int  # grows with every publish (steps, pushes, light changes)
    index: int  # type: ignore[assignment]  # control steps so far (a field, not tuple.index)
    t: float  # sim seconds at the frame
    frame: np.ndarray  # uint8 (H, W, 3) RGB camera frame
    prediction: float  # the network's steering on it, 1/m
    analysis: FrameAnalysis | None  # VisualBackProp's, when the control loop made one (recording)
    applied: float | None  # the steering the wheels held from this frame on (None: not yet)
    human: bool
    counters: Counters


class Laps:
    """Wall and CPU time (this thread's) of consecutive stages, in milliseconds, into `stats`."""

    def __init__(self, stats):
        self.stats = stats
        self._wall, self._cpu = time.perf_counter(), time.thread_time()

    def __call__(self, stage: str) -> None:
        wall, cpu = time.perf_counter(), time.thread_time()
        self.stats[f"{stage}_ms"].append(1000 * (wall - self._wall))
        self.stats[f"{stage}_cpu_ms"].append(1000 * (cpu - self._cpu))
        self._wall, self._cpu = wall, cpu


class DriveRunner:
    """The control thread of one drive and the monitor's view of it (`show`)."""

    def __init__(
        self,
        shared: Shared,
        tab: TabState,
        widgets: Widgets,
        rendered: Rendered,
        panels: PanelWorker,
        client: viser.ClientHandle,
        on_status: Callable[[Live | None, str], None],
    ):
        self.shared, self.tab, self.w, self.rendered = shared, tab, widgets, rendered
        self.panels, self.client = panels, client
        self._on_status = on_status  # (latest, state text): the Drive folder's counters
        self.analyzer = Analyzer(shared.model)  # the control loop's own model copy
        self._display = Analyzer(shared.model)  # the monitor's: saliency of the frames shown
        self.drive: LiveDrive | None = None
        self.recorder: DriveRecorder | None = None
        self.human: float | None = None  # the person's steering while held, 1/m
        self.uid = next(_DRIVE_IDS)
        self.roi: Roi = self.analyzer.roi
        self.camera: GroundCamera | None = None
        self.state = "stopped"  # "starting", "driving", "paused", "end of the road", "failed: ..."
        self._latest: Live | None = None
        self._lock = threading.Lock()
        self._rec_lock = threading.Lock()  # the recorder is swapped between two steps only
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._running = threading.Event()  # set while driving (not paused)
        self._stop = threading.Event()
        self.idle = threading.Event()  # set while the loop waits, paused, between two steps
        self._thread: threading.Thread | None = None
        self._shown: tuple[int, str] | None = None
        self._shown_version = 0
        self._last_analysis: tuple[tuple[int, str], FrameAnalysis] | None = None
        # For the benchmark: when each step ended, and each stage's wall and CPU milliseconds
        # ("sim_ms", "sim_cpu_ms", ...: network, sim, record; analyse, compose, push).
        self.stats: collections.defaultdict[str, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=2000)
        )
        self.shown = self.skipped = 0  # monitor images shown, and steps never shown

    @property
    def active(self) -> bool:
        """A drive owns the tab's monitor (from Start to Stop)."""
        return self._thread is not None

    def start(self, setup: DriveSetup) -> None:
        """Stop any drive under way and start a new one (built in the control thread)."""
        self.stop()
        self._stop.clear()
        self._running.set()
        self.state = "starting"
        self._latest, self._shown = None, None
        self.shown = self.skipped = 0
        self._thread = threading.Thread(
            target=self._run, args=(setup,), name=f"drive-{self.client.client_id}", daemon=True
        )
        self._thread.start()
        self.tab.dirty.set()

    def pause(self, paused: bool) -> None:
        if self.drive is not None and self.state in ("driving", "paused"):
            self.state = "paused" if paused else "driving"
        if not paused:
            self.idle.clear()
        (self._running.clear if paused else self._running.set)()
        self.tab.dirty.set()

    @property
    def paused(self) -> bool:
        return not self._running.is_set()

    def command(self, name: str, value) -> None:
        """Run `name` ("push": metres, "light": what `LiveDrive.lit` made) between two steps."""
        self._commands.put((name, value))

    def stop(self) -> DriveRecorder | None:
        """End the drive (the monitor goes back to the recordings); returns the recorder still
        open, for the caller to close."""
        self._stop.set()
        self._running.set()
        if self._thread is not None:
            self._thread.join()
        self._thread, self.drive = None, None
        self.state = "stopped"
        return self.take_recorder()

    def set_recorder(self, rec: DriveRecorder) -> None:
        """Record from the next step on."""
        with self._rec_lock:
            self.recorder = rec

    def take_recorder(self) -> DriveRecorder | None:
        """Stop handing steps to the recorder; it, for the caller to close."""
        with self._rec_lock:
            rec, self.recorder = self.recorder, None
        return rec

    # --- the control thread -------------------------------------------------------------------

    def _run(self, setup: DriveSetup) -> None:
        try:
            drive = LiveDrive(setup)
            self.roi = getattr(self.shared.model, "roi", None) or drive.camera.default_roi()
            cam = drive.camera
            self.camera = GroundCamera.from_calibration(cam.calibration(), cam.width, cam.height)
            self.drive = drive
            self._publish(drive, drive.frame, self._predict(drive.frame), None, None, False)
            self.state = "driving" if self._running.is_set() else "paused"
            self._loop(drive, Pacer(setup.rate_hz))
        except Exception as e:  # a bug or a bad world must not leave the tab without a word
            traceback.print_exc()
            self.state = f"failed: {type(e).__name__}: {e}"
            self._on_status(self._latest, self.state)

    def _loop(self, drive: LiveDrive, pacer: Pacer) -> None:
        while not self._stop.is_set():
            self._run_commands(drive)
            if not self._running.is_set():
                self.idle.set()
                self._running.wait(0.1)
                pacer.restart()  # a pause is not lateness
                continue
            self.idle.clear()
            pacer.wait(self._stop)
            if self._stop.is_set():
                return
            self.step_once(drive)
            if drive.done:
                self._running.clear()
                self.state = "end of the road"
                self._on_status(self._latest, self.state)

    def _run_commands(self, drive: LiveDrive) -> None:
        while True:
            try:
                name, value = self._commands.get_nowait()
            except queue.Empty:
                return
            if name == "push":
                drive.push(value)
            elif name == "light":
                drive.use_light(value)
            frame = drive.frame  # the view from where the car is now, not yet decided on
            self._publish(drive, frame, self._predict(frame), None, None, self.human is not None)

    def step_once(self, drive: LiveDrive) -> None:
        """One control step: the network on the frame, the car moved, the result published."""
        lap = Laps(self.stats)
        frame, human = drive.frame, self.human
        with self._rec_lock:
            rec = self.recorder
        a = self.analyzer.analyse(frame, self.roi, DEFAULT_METHOD) if rec is not None else None
        kappa = a.prediction if a is not None else self._predict(frame)
        lap("network")
        step = drive.step(kappa, human)
        lap("sim")
        if rec is not None and a is not None:
            rec.add(step, a.mask)
        lap("record")
        self._publish(drive, frame, kappa, a, step.applied, step.human)
        self.stats["step_wall"].append(time.monotonic())

    def _predict(self, frame: np.ndarray) -> float:
        """The network's steering on `frame` (1/m): one forward pass, no saliency."""
        spec = self.analyzer.spec
        x = roi_to_network_input(crop_resize(frame, self.roi, spec.size), spec.colour)
        return float(self.analyzer.predict(x)[0])

    def _publish(
        self,
        drive: LiveDrive,
        frame: np.ndarray,
        prediction: float,
        a: FrameAnalysis | None,
        applied: float | None,
        human: bool,
    ) -> None:
        """Make `frame` and what was decided on it the latest; wake the monitor."""
        c = drive.counters()
        with self._lock:
            version = (self._latest.version + 1) if self._latest is not None else 1
            t = c.time_s - (drive.sim.dt if applied is not None else 0.0)  # at the frame
            self._latest = Live(version, c.steps, t, frame, prediction, a, applied, human, c)
        self.tab.dirty.set()

    def latest(self) -> Live | None:
        with self._lock:
            return self._latest

    # --- the monitor's side (called by the tab's monitor worker) -------------------------------

    def show(self, s: ViewState) -> bool:
        """Show the latest step on the monitor, and hand it to the panels when paused; False
        when no drive owns the monitor (the recordings show)."""
        if not self.active:
            return False
        live = self.latest()
        if live is None or self.camera is None:
            if self._shown != (0, "starting"):
                self.w.monitor.image = monitor.placeholder(f"drive: {self.state} ...")
                self._shown = (0, "starting")
            self._on_status(None, self.state)
            return True
        a = self._analysis_for(live, s.method)
        key = FrameKey(-self.uid, live.version, s.method, a.roi)
        if self._shown != (live.version, s.method):
            self._push(live, a, key)
        self._on_status(live, self.state)
        if self._running.is_set():
            self.panels.drop()  # the layers, shift test and 3D view are for the paused drive
        else:
            self.rendered.state = s
            self.panels.submit(PanelJob(s, key, a, self.camera, live.applied))
        return True

    def _analysis_for(self, live: Live, method: Method) -> FrameAnalysis:
        """The latest frame's analysis with the tab's saliency method, computed here on the
        monitor's time (the control loop's own when it made one)."""
        if method == DEFAULT_METHOD and live.analysis is not None:
            return live.analysis
        key = (live.version, method)
        if self._last_analysis is not None and self._last_analysis[0] == key:
            return self._last_analysis[1]
        lap = Laps(self.stats)
        a = self._display.analyse(live.frame, self.roi, method)
        lap("analyse")
        self._last_analysis = (key, a)
        return a

    def _push(self, live: Live, a: FrameAnalysis, key: FrameKey) -> None:
        drive, camera = self.drive, self.camera
        if drive is None or camera is None:
            return  # stopped meanwhile
        lap = Laps(self.stats)
        setup = drive.setup
        name = f"drive: {setup.scenario} seed {setup.seed} ({drive.light})"
        info = FrameInfo(name, live.index, live.index + 1, live.t, live.applied, camera.assumed)
        img = monitor.compose_monitor(a, camera, info)
        lap("compose")
        if self.tab.closed.is_set():
            return
        with self.client.atomic():
            self.w.monitor.image = img  # viser encodes the JPEG here, in this thread
        lap("push")
        if self._shown is not None and self._shown[0] > 0:
            self.skipped += max(0, live.version - self._shown_version - 1)
        self.shown += 1
        self._shown, self._shown_version = (live.version, a.method), live.version
        r = self.rendered
        r.monitor, r.prediction, r.analysis, r.key, r.error = img, a.prediction, a, key, None
        r.renders += 1
