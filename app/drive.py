"""The tab's Drive folder: drive the road world live with the loaded model steering.

Pick a scenario and a seed (or a random unseen one, above 10,000), press Start: the car drives
in closed loop at the control rate chosen (`app.driveloop`), the monitor shows the live frame,
and the folder's counters give the distance, the time, the interventions and the paper's
autonomy. Take over with the steering slider (away from 0: you steer; 0 or "Hand back": the
network), push the car sideways, change the light; Pause to study the frame in the Layers and
Shift test tabs. Record writes the drive to the server's record folder and lists it with the
recordings. Every value from the browser is checked here (`app.inputs`) before it is used.
"""

from __future__ import annotations

import threading
import time
import traceback

import numpy as np
import viser

from app import inputs
from app.controls import Controls
from app.driveloop import DriveRunner, Live
from app.driverec import DriveRecorder
from app.panels import PanelWorker
from app.render import TEXT_HZ, MonitorWorker
from app.shared import Shared
from app.state import Rendered, TabState
from app.text import md_text
from app.widgets import Widgets, recordings_table
from pilotnet.errors import PilotNetError
from pilotnet.options import DEFAULT_METHOD
from pilotnet.sim.scenarios import SCENARIOS
from pilotnet.training.live import LIGHTS, MAX_RATE_HZ, DriveSetup

DRAWN_LIGHT = "as the seed drew"
RANDOM_SEEDS = (10_001, 2**31 - 1)  # "random" draws from here: seeds no shipped model trained on
MAX_SEED = 2**31 - 1
STEER_RANGE = 0.1  # 1/m either way: a 10 m radius
PUSH_RANGE = 1.0  # m either way: up to the intervention distance


class DriveWidgets:
    """The Drive folder's handles, placed right after the Recording folder."""

    def __init__(self, gui, order: float | None, can_record: bool):
        with gui.add_folder("Drive", order=order, expand_by_default=False):
            self.scenario = gui.add_dropdown(
                "Scenario", tuple(SCENARIOS), initial_value="mixed-random"
            )
            self.seed = gui.add_number("Seed", 10_000, min=0, max=MAX_SEED, step=1)
            self.random = gui.add_checkbox("Random unseen seed", initial_value=True)
            self.rate = gui.add_slider(
                "Control rate (Hz)", min=5, max=int(MAX_RATE_HZ / 2), step=1, initial_value=20
            )
            self.start = gui.add_button("Start drive", icon=viser.Icon.CAR)
            self.pause = gui.add_checkbox("Pause drive", initial_value=False)
            self.stop = gui.add_button("Stop drive", icon=viser.Icon.PLAYER_STOP)
            self.counters = gui.add_markdown("No drive yet: pick a scenario and press Start.")
            self.steer = gui.add_slider(
                "Your steering (1/m)",
                min=-STEER_RANGE,
                max=STEER_RANGE,
                step=0.002,
                initial_value=0.0,
                hint="Away from 0 you steer (positive: left); at 0 the network steers.",
            )
            self.hand_back = gui.add_button("Hand back to the network")
            self.push_by = gui.add_slider(
                "Push by (m, left +)", min=-PUSH_RANGE, max=PUSH_RANGE, step=0.05, initial_value=0.5
            )
            self.push = gui.add_button("Push the car sideways")
            self.light = gui.add_dropdown(
                "Light", (DRAWN_LIGHT, *LIGHTS), initial_value=DRAWN_LIGHT
            )
            self.record = gui.add_button(
                "Record",
                icon=viser.Icon.PLAYER_RECORD,
                disabled=not can_record,
                hint=None if can_record else "Start the server with --record-dir DIR to record.",
            )


class DriveMode:
    """One tab's live drive: the Drive folder's callbacks, its runner and its recording."""

    def __init__(
        self,
        shared: Shared,
        tab: TabState,
        widgets: Widgets,
        rendered: Rendered,
        panels: PanelWorker,
        monitor: MonitorWorker,
        controls: Controls,
    ):
        self.shared, self.tab, self.w, self.controls = shared, tab, widgets, controls
        self.client = widgets.client
        self.monitor = monitor
        order = getattr(widgets.method, "order", None)  # the Saliency folder's first widget
        self.dw = DriveWidgets(
            self.client.gui, None if order is None else order - 1.5, shared.record_dir is not None
        )
        self.runner = DriveRunner(shared, tab, widgets, rendered, panels, self.client, self.status)
        monitor.live = self.runner
        self._text_lock = threading.Lock()
        self._text_time = 0.0
        self._record_lock = threading.Lock()
        self.recorded: list = []  # paths written by this tab

    def wire(self) -> None:
        d = self.dw
        d.start.on_click(lambda _e: self.start())
        d.pause.on_update(lambda _e: self.runner.pause(bool(d.pause.value)))
        d.stop.on_click(lambda _e: self.stop())
        d.steer.on_update(lambda _e: self._steer())
        d.hand_back.on_click(lambda _e: self._hand_back())
        d.push.on_click(lambda _e: self.push())
        d.light.on_update(lambda _e: self._light())
        d.record.on_click(lambda _e: self.toggle_record())

    def setup(self) -> DriveSetup | None:
        """The drive the folder asks for, checked; None (and a notification) when refused."""
        d = self.dw
        scenario = inputs.choice(d.scenario.value, tuple(SCENARIOS))
        rate = inputs.slider(d.rate)
        seed = inputs.number(d.seed.value, 0, MAX_SEED)
        light = inputs.choice(d.light.value, (DRAWN_LIGHT, *LIGHTS))
        if scenario is None or rate is None or seed is None or light is None:
            self._tell("Drive not started", "A scenario, seed, rate or light was not valid.")
            return None
        if d.random.value:
            seed = int(np.random.default_rng().integers(*RANDOM_SEEDS))
            d.seed.value = seed
        return DriveSetup(
            scenario, int(seed), float(rate), light=None if light == DRAWN_LIGHT else light
        )

    def start(self) -> None:
        setup = self.setup()
        if setup is None:
            return
        self._finish_recording(self.runner.stop())
        self.tab.update(playing=False)  # the recording's playback would fight for the monitor
        with self.controls.quietly():
            self.w.play.value = False
            self.dw.pause.value = False
            self.dw.steer.value = 0.0
        self.runner.human = None
        self.runner.start(setup)

    def stop(self) -> None:
        """End the drive: the monitor shows the selected recording again."""
        self._finish_recording(self.runner.stop())
        self.monitor.shown_key = None  # the recording's frame is pushed again
        self.tab.dirty.set()
        self.status(self.runner.latest(), "stopped")

    def _steer(self) -> None:
        v = inputs.slider(self.dw.steer)
        if v is None:  # refused: back to the network
            self._hand_back()
            return
        self.runner.human = float(v) if abs(v) > 1e-9 else None

    def _hand_back(self) -> None:
        self.runner.human = None
        with self.controls.quietly():
            self.dw.steer.value = 0.0

    def push(self) -> None:
        v = inputs.slider(self.dw.push_by)
        if v is None or not self.runner.active:
            self._tell("No push", "Start a drive first." if v is not None else "Not a distance.")
            return
        self.runner.command("push", float(v))

    def _light(self) -> None:
        light = inputs.choice(self.dw.light.value, (DRAWN_LIGHT, *LIGHTS))
        drive = self.runner.drive
        if light is None or drive is None:
            return  # a refused value, or no drive yet: Start uses the folder's choice
        try:
            lit = drive.lit(None if light == DRAWN_LIGHT else light)
        except PilotNetError as e:
            self._tell("Light not changed", str(e))
            return
        self.runner.command("light", lit)

    def toggle_record(self) -> None:
        """Start recording the drive, or stop and list the recording."""
        folder = self.shared.record_dir
        drive = self.runner.drive
        if self.runner.recorder is not None:
            self._finish_recording(self.runner.take_recorder())
            return
        if folder is None or drive is None:
            self._tell("Not recording", "Start a drive first." if folder else "No record folder.")
            return
        try:
            rec = DriveRecorder(drive, folder, self.runner.roi, DEFAULT_METHOD)
        except PilotNetError as e:
            self._tell("Not recording", str(e))
            return
        self.runner.set_recorder(rec)
        self.dw.record.label = "Stop recording"

    def _finish_recording(self, rec: DriveRecorder | None) -> None:
        """Close `rec` (if any) and list its file with the recordings."""
        self.dw.record.label = "Record"
        if rec is None:
            return
        path = rec.stop()
        if path is None:
            self._tell("Recording failed", rec.error or "unknown error")
            return
        self.recorded.append(path)
        with self._record_lock:
            catalog = self.shared.add_recording(path)
            self.tab.catalog = catalog
            with self.controls.quietly():
                self.w.recording.options = tuple(i.label() for i in catalog)
            self.w.rec_info.content = recordings_table(catalog)
        self.client.add_notification(
            "Drive recorded", f"{path.name}: {rec.steps} steps", auto_close_seconds=6
        )

    def status(self, live: Live | None, state: str) -> None:
        """The counters in the Drive folder, at most TEXT_HZ times a second while driving."""
        with self._text_lock:
            now = time.monotonic()
            final = state != "driving"
            if not final and now - self._text_time < 1.0 / TEXT_HZ:
                return
            text = counters_text(live, state, self.runner)
            if self.dw.counters.content != text:
                self.dw.counters.content = text
            self._text_time = now

    def _tell(self, title: str, reason: str) -> None:
        self.client.add_notification(title, reason, color="yellow", auto_close_seconds=5)

    def close(self) -> None:
        """The tab is gone: stop the drive, keep what was recorded, and wait for the monitor's
        worker, busy with the drive's frames until now, to end (a thread still inside the
        model when the process exits aborts it)."""
        try:
            self._finish_recording(self.runner.stop())
        except Exception:
            traceback.print_exc()
        if self.tab.closed.is_set():
            self.tab.dirty.set()
            self.monitor.join(timeout=10.0)


def counters_text(live: Live | None, state: str, runner: DriveRunner) -> str:
    """The Drive folder's counters as markdown (the state text escaped: it may hold an error)."""
    if live is None:
        return f"**{md_text(state)}**"
    c = live.counters
    auto = "-" if c.autonomy is None else f"{c.autonomy:.1f}%"
    who = "you" if live.human else "the network"
    drive = runner.drive
    rate = f" at {drive.setup.rate_hz:g} Hz" if drive is not None else ""
    lines = [
        f"**{md_text(state)}**{rate}, steering: {who}",
        f"distance **{c.distance_m:.0f} m**, time **{c.time_s:.1f} s** "
        f"(network {c.network_s:.1f} s)",
        f"interventions **{c.interventions}**, autonomy **{auto}**",
        f"offset {c.lateral_offset_m:+.2f} m, steps {c.steps}, "
        f"shown {runner.shown}, not shown {runner.skipped}",
    ]
    rec = runner.recorder
    if rec is not None:
        lines.append(f"recording {md_text(rec.path.name)}: {rec.steps} steps")
    return "<br/>".join(lines)
