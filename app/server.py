"""The viser server: one PilotNet monitor per browser tab, each with its own state and render worker.

Slider callbacks only write the new value into the tab's `ViewState` and wake the tab's render
worker; the worker takes the latest state, computes, and pushes a few combined images, at most
`MAX_PUSH_HZ` times per second. Dragging a slider therefore never queues renders, and the image
always ends on the final value (see docs/browser-testing.md for the measurements behind this).
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import viser

from app import assets, monitor
from app.analysis import DEFAULT_METHOD, Analyzer, FrameAnalysis, saliency_methods
from app.catalog import RecordingInfo, build_catalog, read_sidecar_roi, write_sidecar_roi
from app.export import (
    analysed_name,
    export_analysed,
    export_video,
    figure_bytes,
    png_bytes,
    video_name,
)
from app.geometry import GroundCamera
from app.monitor import FrameInfo
from app.scene import RoadScene
from app.shiftview import CurveRequest, CurveWorker, class1_of, predict_roi, shifted_test_image
from pilotnet.errors import PilotNetError
from pilotnet.preprocess import Roi
from pilotnet.shift import DEFAULT_CLASS1_SHARE

FIGURE_LABELS = {
    "Mask creation (Fig. 3)": "mask_creation",
    "Salient objects (Fig. 4)": "salient_objects",
    "ROI panels (Fig. 7)": "roi_panels",
    "Steering vs shift (Fig. 8)": "steering_vs_shift",
    "Shift data (CSV)": "shift_csv",
    "All of them (zip)": "all",
}
SCENE_PLAYBACK_HZ = 10.0  # the 3D view's ground image is the heavier message
SETTLE_S = 0.15  # quiet time after a new frame before the secondary panels are computed
MAX_PUSH_HZ = 40.0  # the browser shows ~30 images/s; more only builds a queue
JPEG_QUALITY = 85


@dataclass
class ViewState:
    """Everything one tab's view depends on; copied as a snapshot by the render worker."""

    recording: int = 0  # index into the catalog
    frame: int = 0
    method: str = DEFAULT_METHOD
    playing: bool = False
    fps: float = 10.0
    class1_shift: int = 0  # network pixels
    class2_shift: int = 0
    whole_shift: int = 0
    auto_threshold: bool = True  # the library's default: Class 1 covers a fixed share of the ROI
    threshold: float = 0.5
    dilation_px: int = 30
    layer_step: int = 5
    roi_override: Roi | None = None  # the user's ROI for a log that carries none


@dataclass
class Rendered:
    """What the worker last pushed: kept for "Export figure" and for the tests."""

    monitor: np.ndarray | None = None
    layers: np.ndarray | None = None
    shift: np.ndarray | None = None
    shift_steering: float | None = None
    prediction: float | None = None
    analysis: FrameAnalysis | None = None
    state: ViewState | None = None
    renders: int = 0
    error: str | None = None


class Explorer:
    """The server: the model, the catalog of recordings, and a `ClientSession` per browser tab."""

    def __init__(
        self,
        paths: list[str | Path],
        model: torch.nn.Module,
        host: str = "127.0.0.1",
        port: int = 8080,
        model_label: str = "",
        verbose: bool = False,
    ):
        self.model = model.eval()
        self.model_label = model_label
        # One thread per forward pass: each tab has its own render and curve workers, and a
        # PilotNet forward is tiny (27 M multiply-adds), so intra-op threads only contend.
        self._torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        self.catalog: list[RecordingInfo] = build_catalog(paths)
        self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
        # The share button is the only part of the client that reaches the internet.
        self.server.gui.configure_theme(
            show_share_button=False,
            control_width="large",
            titlebar_content=None,
            brand_color=(42, 125, 42),
        )
        self.sessions: dict[int, ClientSession] = {}
        self.recent_stats: collections.deque = collections.deque(maxlen=16)  # of closed tabs
        self._lock = threading.Lock()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.port}"

    def _connect(self, client: viser.ClientHandle) -> None:
        session = ClientSession(self, client)
        with self._lock:
            self.sessions[client.client_id] = session
        session.start()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()
            self.recent_stats.append({k: list(v) for k, v in session.stats.items()})

    def stop(self) -> None:
        with self._lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:
            s.close()
        self.server.stop()
        torch.set_num_threads(self._torch_threads)  # the process may go on (tests, `demo`)


class ClientSession:
    """One browser tab: its GUI handles, its state, its recordings and its render worker."""

    def __init__(self, explorer: Explorer, client: viser.ClientHandle):
        self.explorer = explorer
        self.client = client
        first_ok = next((i for i, r in enumerate(explorer.catalog) if not r.error), 0)
        self.state = ViewState(recording=first_ok)
        self.rendered = Rendered()
        self.analyzer = Analyzer(explorer.model)
        self._lock = threading.Lock()
        self._dirty = threading.Event()
        self._closed = threading.Event()
        self._worker = threading.Thread(
            target=self._run, name=f"render-{client.client_id}", daemon=True
        )
        self._recordings: dict[int, object] = {}  # catalog index -> open Recording
        self._failed: dict[int, str] = {}
        self._analysis_key: tuple | None = None
        self._analysis: FrameAnalysis | None = None
        self._layers_key: tuple | None = None
        self._monitor_key: tuple | None = None
        self._shift_key: tuple | None = None
        self._class1_key: tuple | None = None
        self._class1: np.ndarray | None = None
        self._scene_key: tuple | None = None
        self._scene_time = 0.0
        self.curves = CurveWorker(explorer.model, self._dirty.set)
        self._quiet = False  # set while the worker moves a slider itself (playback)
        self._render_started = 0.0
        self._next_tick = 0.0
        self._export_thread: threading.Thread | None = None
        self._panel_job: tuple | None = None
        self._panel_wake = threading.Event()
        self._panel_model = copy.deepcopy(explorer.model).eval()  # the panels' own forward passes
        self._panels = threading.Thread(
            target=self._run_panels, name=f"panels-{client.client_id}", daemon=True
        )
        self._changed_at = time.monotonic()
        # Server-side timings (ms) for the benchmark: input -> monitor pushed, and compute only.
        self.stats: dict[str, collections.deque] = {
            "input_to_push_ms": collections.deque(maxlen=500),
            "monitor_ms": collections.deque(maxlen=500),
        }
        self._build_gui()
        self.scene = RoadScene(client)

    # ---- state -------------------------------------------------------------------------------
    def update(self, **changes) -> None:
        """Apply GUI changes to the state and wake the worker; nothing heavy runs here."""
        with self._lock:
            for k, v in changes.items():
                setattr(self.state, k, v)
            self._changed_at = time.monotonic()
        self._dirty.set()

    def snapshot(self) -> ViewState:
        with self._lock:
            return dataclasses.replace(self.state)

    def _snapshot_timed(self) -> tuple[ViewState, float]:
        with self._lock:
            return dataclasses.replace(self.state), self._changed_at

    # ---- GUI ---------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.client.gui
        cat = self.explorer.catalog
        gui.add_html(assets.style_html())
        gui.add_html(
            f'<img src="{assets.logo_url()}" alt="PilotNet explorer" style="height:28px"/>'
        )
        with gui.add_folder("Recording"):
            options = [i.label() for i in cat] or ["(no recordings)"]
            first = self.state.recording
            self.gui_recording = gui.add_dropdown(
                "Recording", tuple(options), initial_value=options[first if cat else 0]
            )
            self.gui_rec_info = gui.add_html(self._recordings_table())
            n = max(1, cat[first].frames) if cat else 1
            self.gui_frame = gui.add_slider(
                "Frame", min=0, max=max(1, n - 1), step=1, initial_value=0
            )
            self.gui_time = gui.add_markdown("t = 0.00 s")
            self.gui_steps = gui.add_button_group("Step", ("<<", "<", ">", ">>"))
            self.gui_play = gui.add_checkbox("Play", initial_value=False)
            self.gui_fps = gui.add_slider("Frame rate", min=1, max=30, step=1, initial_value=10)
        with gui.add_folder("Saliency"):
            methods = saliency_methods()
            self.gui_method = gui.add_dropdown("Method", methods, initial_value=methods[0])
        with gui.add_folder("Shift test"):
            self.gui_c1 = gui.add_slider("Class 1 shift", min=-40, max=40, step=1, initial_value=0)
            self.gui_c2 = gui.add_slider("Class 2 shift", min=-40, max=40, step=1, initial_value=0)
            self.gui_whole = gui.add_slider(
                "Whole-image shift", min=-40, max=40, step=1, initial_value=0
            )
            self.gui_auto = gui.add_checkbox(
                f"Auto threshold (Class 1 = {DEFAULT_CLASS1_SHARE:.0%} of the ROI)",
                initial_value=True,
            )
            self.gui_threshold = gui.add_slider(
                "Threshold", min=0.05, max=0.95, step=0.05, initial_value=0.5, disabled=True
            )
            self.gui_dilation = gui.add_slider(
                "Dilation (px)", min=0, max=60, step=1, initial_value=30
            )
        with gui.add_folder("Layers"):
            self.gui_step = gui.add_slider("Build-up step", min=0, max=5, step=1, initial_value=5)
        with gui.add_folder("ROI", expand_by_default=False):
            self.gui_roi_note = gui.add_markdown("")
            self.gui_roi_left = gui.add_slider(
                "ROI left", min=0.0, max=0.95, step=0.01, initial_value=0.0
            )
            self.gui_roi_top = gui.add_slider(
                "ROI top", min=0.0, max=0.95, step=0.01, initial_value=0.45
            )
            self.gui_roi_width = gui.add_slider(
                "ROI width", min=0.05, max=1.0, step=0.01, initial_value=1.0
            )
            self.gui_roi_height = gui.add_slider(
                "ROI height", min=0.05, max=1.0, step=0.01, initial_value=0.5
            )
            self.gui_roi_save = gui.add_button("Save ROI next to the log")
        with gui.add_folder("Export"):
            self.gui_export = gui.add_button("Export figure", icon=viser.Icon.PHOTO)
            self.gui_fig_kind = gui.add_dropdown(
                "Paper figure", tuple(FIGURE_LABELS), initial_value=next(iter(FIGURE_LABELS))
            )
            self.gui_fig_format = gui.add_dropdown(
                "Format", ("png", "svg", "pdf"), initial_value="png"
            )
            self.gui_fig_export = gui.add_button("Export paper figure", icon=viser.Icon.CHART_LINE)
            self.gui_range = gui.add_multi_slider(
                "Frames", min=0, max=max(1, n - 1), step=1, initial_value=(0, max(1, n - 1))
            )
            self.gui_video = gui.add_button("Export video (MP4)", icon=viser.Icon.MOVIE)
            self.gui_analysed = gui.add_button(
                "Export analysed log (MCAP)", icon=viser.Icon.DATABASE
            )
            self.gui_progress = gui.add_progress_bar(0.0, visible=False)
        with gui.add_folder("Help", expand_by_default=False):
            gui.add_markdown(assets.help_html())
            if self.explorer.model_label:
                gui.add_markdown(f"Model: `{self.explorer.model_label}`")

        self.panel = gui.add_panel()
        with self.panel.add_tab("Monitor", icon=viser.Icon.DEVICE_DESKTOP):
            blank = monitor.placeholder("loading ...", (monitor.WIDTH, 540))
            self.gui_monitor = gui.add_image(blank, format="jpeg", jpeg_quality=JPEG_QUALITY)
        with self.panel.add_tab("Layers", icon=viser.Icon.STACK_2):
            self.gui_layers = gui.add_image(
                monitor.placeholder("pause to see the layers", (monitor.WIDTH, 300)), format="jpeg"
            )
        with self.panel.add_tab("Shift test", icon=viser.Icon.ARROWS_HORIZONTAL):
            self.gui_shift = gui.add_image(
                monitor.placeholder("computing ...", (monitor.WIDTH, 300)), format="jpeg"
            )
        self.panel.dock_left()
        self.panel.set_width(monitor.WIDTH + 40)
        gui.main_panel.dock_right()  # the 3D view gets the middle, between monitor and controls
        self._wire_callbacks()
        self._sync_roi_controls()

    def _recordings_table(self) -> str:
        rows = "".join(
            f"<tr><td>{i.name}</td><td>{'-' if i.error else f'{i.duration_s:.1f} s'}</td>"
            f"<td>{'-' if i.error else i.frames}</td>"
            f"<td>{'?' if i.error else ('yes' if i.has_steering else 'no')}</td></tr>"
            for i in self.explorer.catalog
        )
        return (
            '<table class="pilotnet-table"><tr><th>recording</th><th>duration</th><th>frames</th>'
            f"<th>steering</th></tr>{rows}</table>"
        )

    def _wire_callbacks(self) -> None:
        def on(handle, fn):
            handle.on_update(lambda _event: None if self._quiet else fn())

        on(self.gui_frame, lambda: self.update(frame=int(self.gui_frame.value)))
        on(self.gui_method, lambda: self.update(method=str(self.gui_method.value)))
        on(self.gui_c1, lambda: self.update(class1_shift=int(self.gui_c1.value)))
        on(self.gui_c2, lambda: self.update(class2_shift=int(self.gui_c2.value)))
        on(self.gui_whole, lambda: self.update(whole_shift=int(self.gui_whole.value)))
        on(self.gui_threshold, lambda: self.update(threshold=float(self.gui_threshold.value)))
        on(self.gui_auto, self._toggle_auto)
        on(self.gui_dilation, lambda: self.update(dilation_px=int(self.gui_dilation.value)))
        on(self.gui_step, lambda: self.update(layer_step=int(self.gui_step.value)))
        on(self.gui_fps, lambda: self.update(fps=float(self.gui_fps.value)))
        on(self.gui_play, self._toggle_play)
        on(self.gui_recording, self._select_recording)
        for h in (self.gui_roi_left, self.gui_roi_top, self.gui_roi_width, self.gui_roi_height):
            on(h, self._roi_moved)
        self.gui_steps.on_click(lambda event: self._step(str(event.target.value)))
        self.gui_roi_save.on_click(lambda event: self._save_roi(event.client))
        self.gui_export.on_click(lambda event: self._export_figure(event.client))
        self.gui_fig_export.on_click(lambda event: self._export_paper_figure(event.client))
        self.gui_video.on_click(lambda event: self._start_export("video"))
        self.gui_analysed.on_click(lambda event: self._start_export("analysed"))

    def _toggle_auto(self) -> None:
        self.gui_threshold.disabled = bool(self.gui_auto.value)
        self.update(auto_threshold=bool(self.gui_auto.value))

    def _toggle_play(self) -> None:
        self._next_tick = time.monotonic()
        self.update(playing=bool(self.gui_play.value))

    def _step(self, which: str) -> None:
        n = self._frame_count()
        delta = {"<<": -10, "<": -1, ">": 1, ">>": 10}[which]
        self.gui_frame.value = int(np.clip(self.snapshot().frame + delta, 0, max(0, n - 1)))

    def _frame_count(self) -> int:
        s = self.snapshot()
        cat = self.explorer.catalog
        return cat[s.recording].frames if 0 <= s.recording < len(cat) else 0

    def _select_recording(self) -> None:
        labels = [i.label() for i in self.explorer.catalog]
        value = str(self.gui_recording.value)
        if value not in labels:
            return
        idx = labels.index(value)
        info = self.explorer.catalog[idx]
        self.update(recording=idx, frame=0, roi_override=None, playing=False)
        self._quiet = True
        try:
            self.gui_play.value = False
            self.gui_frame.max = max(1, info.frames - 1)
            self.gui_frame.value = 0
            self.gui_range.max = max(1, info.frames - 1)
            self.gui_range.value = (0, max(1, info.frames - 1))
        finally:
            self._quiet = False
        self._sync_roi_controls()

    def _sync_roi_controls(self) -> None:
        """Show the ROI in force for the selected log; editable only when the log carries none."""
        info = self._info()
        if info is None or info.error:
            return
        if info.log_roi is not None:
            roi, editable = info.log_roi, False
            note = "This log carries its own ROI (shown; not editable)."
        else:
            try:
                side = read_sidecar_roi(info.path)
            except PilotNetError:
                side = None
            roi, editable = side or self.analyzer.roi, True
            note = (
                f"No ROI in this log: {'your saved ROI' if side else 'the model default'} is used. "
                f"Move the sliders; saving writes `{info.path.name}.roi.json` next to the log."
            )
        self._quiet = True
        try:
            for h, v in (
                (self.gui_roi_left, roi.left),
                (self.gui_roi_top, roi.top),
                (self.gui_roi_width, roi.width),
                (self.gui_roi_height, roi.height),
            ):
                h.value = round(float(v), 2)
                h.disabled = not editable
            self.gui_roi_save.disabled = not editable
            self.gui_roi_note.content = note
        finally:
            self._quiet = False

    def _roi_moved(self) -> None:
        info = self._info()
        if info is None or info.log_roi is not None:
            return  # the log's own ROI is not editable
        left, top = float(self.gui_roi_left.value), float(self.gui_roi_top.value)
        width = min(float(self.gui_roi_width.value), 1.0 - left)
        height = min(float(self.gui_roi_height.value), 1.0 - top)
        try:
            self.update(roi_override=Roi(left, top, width, height))
        except ValueError:
            pass

    def _save_roi(self, client: viser.ClientHandle | None) -> None:
        info, roi = self._info(), self.snapshot().roi_override
        target = client or self.client
        if info is None or roi is None:
            target.add_notification(
                "Nothing to save", "Move the ROI sliders first.", auto_close_seconds=4
            )
            return
        try:
            side = write_sidecar_roi(info.path, roi)
        except OSError as e:
            target.add_notification("ROI not saved", f"{info.path}: {e}", color="red")
            return
        target.add_notification("ROI saved", str(side), auto_close_seconds=4)

    def _info(self) -> RecordingInfo | None:
        s = self.snapshot()
        cat = self.explorer.catalog
        return cat[s.recording] if 0 <= s.recording < len(cat) else None

    # ---- export ------------------------------------------------------------------------------
    def export_name(self, kind: str, ext: str) -> str:
        s = self.rendered.state or self.snapshot()
        info = self._info()
        stem = Path(info.name).stem if info else "frame"
        return f"{stem}_frame{s.frame:05d}_{s.method}_{kind}.{ext}"

    def _export_figure(self, client: viser.ClientHandle | None) -> None:
        img = self.rendered.monitor
        target = client or self.client
        if img is None:
            target.add_notification(
                "Nothing to export yet", "The monitor has not rendered.", auto_close_seconds=4
            )
            return
        target.send_file_download(
            self.export_name("monitor", "png"), png_bytes(img), save_immediately=True
        )

    def _export_paper_figure(self, client: viser.ClientHandle | None) -> None:
        target = client or self.client
        a, s = self.rendered.analysis, self.rendered.state
        if a is None or s is None:
            target.add_notification(
                "Nothing to export yet", "The monitor has not rendered.", auto_close_seconds=4
            )
            return
        kind = FIGURE_LABELS[str(self.gui_fig_kind.value)]
        fmt = str(self.gui_fig_format.value)
        threshold = None if s.auto_threshold else s.threshold
        res = self.curves.get(CurveRequest(self._analysis_key, threshold, s.dilation_px))
        note = target.add_notification(
            "Exporting", f"{kind} as {fmt} ...", loading=True, with_close_button=False
        )
        try:
            data, ext = figure_bytes(
                kind,
                fmt,
                self.curves.model,
                a,
                res if not isinstance(res, str) else None,
                shift=s.class1_shift,
            )
        except Exception as e:
            note.remove()
            target.add_notification("Export failed", f"{type(e).__name__}: {e}", color="red")
            return
        note.remove()
        name = self.export_name("figures" if kind == "all" else kind, ext)
        target.send_file_download(name, data, save_immediately=True)

    def _start_export(self, kind: str) -> None:
        """Video or analysed log over the frame range, in a thread, with the progress bar."""
        if self._export_thread is not None and self._export_thread.is_alive():
            self.client.add_notification(
                "Export running", "Wait for the current export.", auto_close_seconds=4
            )
            return
        info = self._info()
        if info is None or info.error:
            self.client.add_notification(
                "Nothing to export", "Open a readable recording first.", auto_close_seconds=4
            )
            return
        lo, hi = (int(v) for v in self.gui_range.value)
        hi = min(hi, info.frames - 1)
        method = self.snapshot().method
        self._export_thread = threading.Thread(
            target=self._run_export, args=(kind, info, lo, hi, method), daemon=True
        )
        self._export_thread.start()

    def _run_export(self, kind: str, info: RecordingInfo, lo: int, hi: int, method: str) -> None:
        bar = self.gui_progress
        bar.value, bar.visible, bar.animated = 0.0, True, True

        def progress(done: int, total: int) -> None:
            bar.value = 100.0 * done / max(1, total)

        try:
            with tempfile.TemporaryDirectory(prefix="pilotnet-export-") as tmp:
                if kind == "video":
                    name = video_name(info.name, lo, hi, method)
                    path = export_video(
                        info.path,
                        Path(tmp) / name,
                        self.curves.model,
                        lo,
                        hi,
                        method,
                        progress=progress,
                    )
                else:
                    name = analysed_name(info.name, lo, hi, method)
                    path = export_analysed(
                        info.path,
                        Path(tmp) / name,
                        self.curves.model,
                        lo,
                        hi,
                        method,
                        progress=progress,
                    )
                data = path.read_bytes()
            self.client.send_file_download(name, data, save_immediately=True)
            self.client.add_notification(
                "Export done", f"{name} ({len(data) / 1e6:.1f} MB)", auto_close_seconds=6
            )
        except Exception as e:  # reported to the user; the temporary folder is already gone
            traceback.print_exc()
            self.client.add_notification("Export failed", f"{type(e).__name__}: {e}", color="red")
        finally:
            bar.visible = False

    # ---- worker ------------------------------------------------------------------------------
    def start(self) -> None:
        self._dirty.set()
        self._worker.start()
        self._panels.start()

    def close(self) -> None:
        self._closed.set()
        self._dirty.set()
        self._panel_wake.set()
        self.curves.close()
        for rec in self._recordings.values():
            try:
                rec.close()  # type: ignore[attr-defined]
            except Exception:
                pass

    def _run(self) -> None:
        last_push = 0.0
        while not self._closed.is_set():
            s = self.snapshot()
            timeout = max(0.0, self._next_tick - time.monotonic()) if s.playing else None
            self._dirty.wait(timeout)
            if self._closed.is_set():
                break
            self._dirty.clear()
            if s.playing and time.monotonic() >= self._next_tick:
                self._advance()
            wait = 1.0 / MAX_PUSH_HZ - (time.monotonic() - last_push)
            if wait > 0:
                time.sleep(wait)
            try:
                state, changed_at = self._snapshot_timed()
                self._render_started = changed_at
                self.render(state)
            except Exception as e:  # a bug must not kill the tab's worker
                traceback.print_exc()
                self.rendered.error = f"{type(e).__name__}: {e}"
            last_push = time.monotonic()

    def _advance(self) -> None:
        s = self.snapshot()
        n = self._frame_count()
        nxt = s.frame + 1 if s.frame + 1 < n else 0
        self._next_tick = max(self._next_tick + 1.0 / s.fps, time.monotonic() - 0.5)
        self.update(frame=nxt)
        self._quiet = True
        try:
            self.gui_frame.value = nxt
        finally:
            self._quiet = False

    def _open(self, idx: int):
        """This tab's open Recording for catalog entry `idx`; raises PilotNetError with the reason."""
        if idx in self._recordings:
            return self._recordings[idx]
        info = self.explorer.catalog[idx]
        if info.error:
            raise PilotNetError(info.error)
        from pilotnet.recordings import open_recording

        rec = open_recording(info.path)
        self._recordings[idx] = rec
        return rec

    def _roi_for(self, info: RecordingInfo, s: ViewState) -> Roi:
        if info.log_roi is not None:
            return info.log_roi
        if s.roi_override is not None:
            return s.roi_override
        try:
            side = read_sidecar_roi(info.path)
        except PilotNetError as e:
            self._notify_once(str(e), "ROI sidecar ignored")
            side = None
        return side or self.analyzer.roi

    def _notify_once(self, reason: str, title: str) -> None:
        if self._failed.get(hash(title + reason)) is None:
            self._failed[hash(title + reason)] = reason
            self.client.add_notification(title, reason, color="red", with_close_button=True)

    def _show_placeholder(self, reason: str) -> None:
        img = monitor.placeholder(reason)
        self.gui_monitor.image = img
        self.rendered.monitor = img
        self.rendered.error = reason

    def render(self, s: ViewState) -> None:
        """Compute the view for state `s` and push it; secondary panels only when nothing is pending."""
        t_begin = time.monotonic()
        cat = self.explorer.catalog
        if not cat:
            self._show_placeholder("no recordings: pass files or folders to `pilotnet serve`")
            return
        info = cat[s.recording]
        try:
            rec = self._open(s.recording)
        except PilotNetError as e:
            self._notify_once(str(e), "Recording cannot be opened")
            self._show_placeholder(str(e))
            return
        roi = self._roi_for(info, s)
        key = (s.recording, s.frame, s.method, roi)
        if key != self._analysis_key:
            try:
                frame = rec[s.frame]
            except PilotNetError as e:  # a corrupt frame: placeholder with the reason, keep serving
                self._show_placeholder(f"frame {s.frame}: {e}")
                return
            self._frame = frame
            self._analysis = self.analyzer.analyse(frame.image, roi, s.method)
            self._analysis_key = key
        a, frame = self._analysis, self._frame
        assert a is not None
        h, w = a.frame.shape[:2]
        camera = GroundCamera.from_recording(rec, w, h)
        if key != self._monitor_key:
            t_s = (frame.timestamp_ns - _first_ns(rec)) / 1e9
            finfo = FrameInfo(info.name, s.frame, len(rec), t_s, frame.steering, camera.assumed)
            img = monitor.compose_monitor(a, camera, finfo)
            if self._closed.is_set():
                return  # the tab went away while we computed
            with self.client.atomic():
                self.gui_monitor.image = img
                self.gui_time.content = (
                    f"t = {t_s:.2f} s of {info.duration_s:.2f} s, frame {s.frame + 1} of {len(rec)}"
                )
            self._monitor_key = key
            done = time.monotonic()
            self.stats["monitor_ms"].append(1000 * (done - t_begin))
            self.stats["input_to_push_ms"].append(1000 * (done - self._render_started))
            r = self.rendered  # updated in place: the panel worker writes other fields
            r.monitor, r.prediction, r.analysis, r.error = img, a.prediction, a, None
        self.rendered.state = s
        self.rendered.renders += 1
        now = time.monotonic()
        if s.playing:
            if key != self._scene_key and now - self._scene_time > 1.0 / SCENE_PLAYBACK_HZ:
                self._update_scene(key, a, camera, frame.steering)
            return  # the other panels are for the paused view
        with self._lock:
            self._panel_job = (s, key, a, camera, frame.steering)
        self._panel_wake.set()

    def _run_panels(self) -> None:
        """The second worker: 3D view, layers and shift test for the latest paused state.

        It runs beside the monitor's worker, so a new frame is never held up by these panels;
        after a frame change it first waits SETTLE_S for more input (the user may be scrubbing).
        """
        last_key = None
        while not self._closed.is_set():
            self._panel_wake.wait()
            self._panel_wake.clear()
            if self._closed.is_set():
                return
            with self._lock:
                job = self._panel_job
            if job is None:
                continue
            if job[1] != last_key:
                while self._panel_wake.wait(SETTLE_S):  # scrubbing: wait for a quiet moment
                    self._panel_wake.clear()
                    if self._closed.is_set():
                        return
                with self._lock:
                    job = self._panel_job
            s, key, a, camera, driver = job
            if self._closed.is_set():
                return
            try:
                if key != self._scene_key:
                    self._update_scene(key, a, camera, driver)
                layers_key = (key, s.layer_step)
                if layers_key != self._layers_key:
                    layers = monitor.compose_layers(a, s.layer_step)
                    self.gui_layers.image = layers
                    self.rendered.layers = layers
                    self._layers_key = layers_key
                self._render_shift(s, key, a)
            except Exception as e:  # a bug must not kill the tab's panels
                traceback.print_exc()
                self.rendered.error = f"{type(e).__name__}: {e}"
            last_key = key

    def _update_scene(self, key: tuple, a: FrameAnalysis, camera: GroundCamera, driver) -> None:
        self.scene.update(camera, a.frame, a.mask_frame, a.prediction, driver)
        self._scene_key, self._scene_time = key, time.monotonic()

    def _render_shift(self, s: ViewState, key: tuple, a: FrameAnalysis) -> None:
        """The shift-test panel: test image at the sliders' shifts, curves when they are ready."""
        threshold = None if s.auto_threshold else s.threshold
        req = CurveRequest(key, threshold, s.dilation_px)
        res = self.curves.get(req)
        if res is None:
            self.curves.request(req, a.frame, a.roi, s.method)
        shift_key = (req, s.class1_shift, s.class2_shift, s.whole_shift, res is None)
        if shift_key == self._shift_key:
            return
        if (key, threshold, s.dilation_px) != self._class1_key:
            self._class1 = class1_of(a.mask_frame, a.roi, threshold, s.dilation_px)
            self._class1_key = (key, threshold, s.dilation_px)
        assert self._class1 is not None
        img, outline = shifted_test_image(
            a.frame, self._class1, a.roi, s.class1_shift, s.class2_shift, s.whole_shift
        )
        steering = predict_roi(self._panel_model, img)
        current = {"class1": s.class1_shift, "class2": s.class2_shift, "whole": s.whole_shift}
        if isinstance(res, str) or res is None:
            shifts = curves = None
            caption = ""
            pending = res or "computing the steering-vs-shift curves ..."
        else:
            shifts = res.shifts
            curves = {"class1": res.class1, "class2": res.class2, "whole": res.whole}
            f = res.fidelity
            caption = (
                f"threshold {res.threshold:.2f}, dilation {res.dilation_px} px: "
                f"Class 1 slope {f.class1_rel:+.2f} x whole, Class 2 {f.class2_rel:+.2f} x whole"
            )
            pending = ""
        panel = monitor.compose_shift(
            img, outline, steering, shifts, curves, current, caption, pending_text=pending
        )
        self.gui_shift.image = panel
        self.rendered.shift = panel
        self.rendered.shift_steering = steering
        self._shift_key = shift_key


def _first_ns(rec) -> int:
    """Log time of the first frame (timestamps without decoding any image)."""
    return int(rec.timestamps_ns[0]) if len(rec) else 0
