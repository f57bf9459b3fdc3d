"""One browser tab: its state, its callbacks, and the two workers that render its views.

Slider callbacks only write the new value into the tab's `ViewState` and wake the render worker;
the worker takes the latest state, computes, and pushes the monitor, at most `MAX_PUSH_HZ` times
per second. Dragging a slider therefore never queues renders, and the image always ends on the
final value. A second worker draws the 3D view, the layers and the shift test once the frame
stays put, so they never hold up the next frame (docs/browser-testing.md has the measurements).
"""

from __future__ import annotations

import collections
import concurrent.futures
import copy
import dataclasses
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import viser

from app import monitor
from app.analysis import DEFAULT_METHOD, Analyzer, FrameAnalysis
from app.catalog import RecordingInfo, read_sidecar_roi, write_sidecar_roi
from app.controls import FIGURE_LABELS, Controls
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
from app.threads import run_in_background_priority
from pilotnet.errors import PilotNetError
from pilotnet.model.roi import Roi

if TYPE_CHECKING:
    from app.server import Explorer

# During playback the 3D view follows at this rate: each 3D update costs the server ~20 ms and a
# browser without a GPU ~0.4 s of CPU (see SCENE_SETTLE_S).
SCENE_PLAYBACK_HZ = 1.0
# The time text beside "Frame" follows at most this often while frames change quickly (playback,
# scrubbing); the readout strip inside the monitor image is always current. Each markdown update
# costs the browser a re-render and layout of the panel: four tabs scrubbing showed 3.7 images/s
# each with the text on every frame and 5.6 without it.
TEXT_HZ = 4.0
# Quiet time after a new frame before the layers and shift-test panels are computed and pushed.
# Panels drawn between the steps of someone stepping through frames (about 3 steps a second)
# delay the next monitor image: at 0.3 s the step latency was 1.46x a bare viser app's, at 1.0 s
# 1.18x (measured when the 3D view was updated with them).
SETTLE_S = 0.6
# The 3D view waits longer: in a browser without a GPU each update costs ~0.4 s of CPU (software
# WebGL redraws the view several times over), against ~0.01 s for a panel image. Four tabs
# scrubbing at once on two cores starve the browser, whose slider messages then come in bursts
# with gaps of up to ~1.1 s; at 0.6 s the 3D view was updated in such gaps 3-13 times per 5 s.
SCENE_SETTLE_S = 1.5
MAX_PUSH_HZ = 40.0  # the browser shows ~30 images/s; more only builds a queue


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


class ClientSession(Controls):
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
        self._cameras: dict[tuple, GroundCamera] = {}
        # The next frame is prepared ahead with its own model copy (hooks are per forward).
        self._prefetcher = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="prefetch")
        self._prefetch_analyzer = Analyzer(explorer.model)
        self._prefetch: tuple | None = None
        self._moves = (0, 0)  # the last two moves between frames shown: the prefetch's guide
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
        self._text_time = 0.0
        self._text_pending: str | None = None  # held back by TEXT_HZ; the panel worker shows it
        self._text_lock = threading.Lock()
        self.curves = CurveWorker(explorer.model, self._dirty.set, explorer.curve_store)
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
        self.prefetch_hits = self.prefetch_misses = 0  # renders that found their frame prepared
        self._build_gui()
        self._wire_callbacks()
        self._sync_roi_controls()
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
        run_in_background_priority()
        bar = self.gui_progress
        bar.value, bar.visible, bar.animated = 0.0, True, True

        def progress(done: int, total: int) -> None:
            bar.value = 100.0 * done / max(1, total)

        try:
            naming, export = (
                (video_name, export_video) if kind == "video" else (analysed_name, export_analysed)
            )
            name = naming(info.name, lo, hi, method)
            with tempfile.TemporaryDirectory(prefix="pilotnet-export-") as tmp:
                path = export(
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
        self._prefetcher.shutdown(wait=False, cancel_futures=True)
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
        from pilotnet.logs.reader import open_recording

        rec = open_recording(info.path)
        self._recordings[idx] = rec
        return rec

    def _prefetch_next(self, rec, s: ViewState, roi: Roi) -> None:
        """Prepare the frame most likely asked for next on the side, while this one is on screen:
        the next one of playback, or the next step of someone stepping through frames one at a
        time (two equal steps in a row; a wrong guess costs a frame's work for nothing).

        Reading and the model release the GIL, so the two overlap on two cores, and a step costs
        only the push of a ready image."""
        if self._closed.is_set():
            return  # the executor is shut down with the tab
        n = len(rec)
        if s.playing:
            nxt = (s.frame + 1) % n
        elif self._moves[0] == self._moves[1] and abs(self._moves[1]) == 1:
            nxt = s.frame + self._moves[1]  # stepping; a scrub's jumps are too irregular to guess
        else:
            return
        if not 0 <= nxt < n:
            return
        key = (s.recording, nxt, s.method, roi)
        if self._prefetch is None or self._prefetch[0] != key:
            if self._prefetch is not None:
                self._prefetch[1].cancel()  # a wrong guess not yet started: drop it
            job = self._prefetcher.submit(
                self._prepare, self._prefetch_analyzer, rec, s.recording, nxt, roi, s.method
            )
            self._prefetch = (key, job)

    def _take_prefetched(self, key: tuple):
        """The prepared view for `key` (waiting for it if it is on its way), or None; raises what
        preparing it raised."""
        if self._prefetch is None or self._prefetch[0] != key:
            return None
        job = self._prefetch[1]
        self._prefetch = None
        if job.cancel():  # still queued behind an older guess: quicker to compute it here
            return None
        return job.result()

    def _prepare(self, analyzer: Analyzer, rec, idx: int, i: int, roi: Roi, method: str):
        """(frame, analysis, monitor image, time text) of frame `i` of catalog entry `idx`;
        PilotNetError for a frame that cannot be read."""
        # Everything below depends on the recording, frame, ROI and method only (the model is
        # the server's), so all tabs share what any of them prepared.
        cache_key = (idx, i, method, roi)
        ready = self.explorer.frame_cache.get(cache_key)
        if ready is not None:
            return ready
        info = self.explorer.catalog[idx]
        frame = rec[i]
        a = analyzer.analyse(frame.image, roi, method)
        h, w = a.frame.shape[:2]
        camera = self._camera_for(idx, rec, w, h)
        t_s = (frame.timestamp_ns - _first_ns(rec)) / 1e9
        finfo = FrameInfo(info.name, i, len(rec), t_s, frame.steering, camera.assumed)
        img = monitor.compose_monitor(a, camera, finfo)
        text = f"t = {t_s:.2f} s of {info.duration_s:.2f} s, frame {i + 1} of {len(rec)}"
        # Other tabs will show these very arrays: an edit in place would change their views too.
        for arr in (img, a.frame, a.roi_rgb, a.mask):
            arr.setflags(write=False)
        self.explorer.frame_cache.put(cache_key, (frame, a, img, text), a.nbytes + img.nbytes)
        return frame, a, img, text

    def _camera_for(self, idx: int, rec, w: int, h: int) -> GroundCamera:
        key = (idx, w, h)
        if self._cameras.get(key) is None:
            self._cameras[key] = GroundCamera.from_recording(rec, w, h)
        return self._cameras[key]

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
        if self._closed.is_set():
            return
        img = monitor.placeholder(reason)
        self._monitor_key = None  # so that the frame shown before comes back when asked for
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
        if key != self._monitor_key:
            try:
                ready = self._take_prefetched(key)
                if ready is None:
                    self.prefetch_misses += 1
                    ready = self._prepare(self.analyzer, rec, s.recording, s.frame, roi, s.method)
                else:
                    self.prefetch_hits += 1
            except PilotNetError as e:  # a corrupt frame: placeholder with the reason, keep serving
                self._show_placeholder(f"frame {s.frame}: {e}")
                return
            frame, a, img, text = ready
            if self._closed.is_set():
                return  # the tab went away while we computed
            with self._text_lock, self.client.atomic():
                self.gui_monitor.image = img
                now = time.monotonic()
                if now - self._text_time >= 1.0 / TEXT_HZ:
                    self.gui_time.content, self._text_time, self._text_pending = text, now, None
                else:
                    self._text_pending = text
            move = 0
            if self._analysis_key is not None and self._analysis_key[0] == s.recording:
                move = s.frame - self._analysis_key[1]
            self._moves = (self._moves[1], move)
            self._frame, self._analysis, self._analysis_key = frame, a, key
            self._monitor_key = key
            done = time.monotonic()
            self.stats["monitor_ms"].append(1000 * (done - t_begin))
            self.stats["input_to_push_ms"].append(1000 * (done - self._render_started))
            r = self.rendered  # updated in place: the panel worker writes other fields
            r.monitor, r.prediction, r.analysis, r.error = img, a.prediction, a, None
        self._prefetch_next(rec, s, roi)
        a, frame = self._analysis, self._frame
        assert a is not None and frame is not None
        camera = self._camera_for(s.recording, rec, *a.frame.shape[1::-1])
        self.rendered.state = s
        self.rendered.renders += 1
        now = time.monotonic()
        if s.playing:
            with self._lock:
                self._panel_job = None  # a paused frame's panels still waiting are not wanted now
            if key != self._scene_key and now - self._scene_time > 1.0 / SCENE_PLAYBACK_HZ:
                self._update_scene(key, a, camera, frame.steering)
            return  # the other panels are for the paused view
        with self._lock:
            self._panel_job = (s, key, a, camera, frame.steering)
        self._panel_wake.set()

    def _run_panels(self) -> None:
        """The second worker: 3D view, layers and shift test for the latest paused state.

        It runs beside the monitor's worker, so a new frame is never held up by these panels;
        after a frame change it first waits SETTLE_S for more input (the user may be scrubbing),
        and the 3D view, dear to draw without a GPU, waits until SCENE_SETTLE_S.
        """
        run_in_background_priority()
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
                if job is None:  # playback started meanwhile
                    continue
            s, key, a, camera, driver = job
            if self._closed.is_set():
                return
            try:
                self._flush_time_text()
                layers_key = (key, s.layer_step)
                if layers_key != self._layers_key:
                    layers = monitor.compose_layers(a, s.layer_step)
                    if self._closed.is_set():
                        return
                    self.gui_layers.image = layers
                    self.rendered.layers = layers
                    self._layers_key = layers_key
                self._render_shift(s, key, a)
                if key != self._scene_key and self._quiet_for(SCENE_SETTLE_S):
                    self._update_scene(key, a, camera, driver)
            except Exception as e:  # a bug must not kill the tab's panels
                traceback.print_exc()
                self.rendered.error = f"{type(e).__name__}: {e}"
            last_key = key

    def _quiet_for(self, seconds: float) -> bool:
        """Whether no input comes until `seconds` after the last one; input that does come is
        left for the panel worker's loop to take."""
        with self._lock:
            since = self._changed_at
        return not self._panel_wake.wait(max(0.0, seconds - (time.monotonic() - since)))

    def _flush_time_text(self) -> None:
        """Show the time text that TEXT_HZ held back (under the lock: the monitor's worker may be
        writing a newer one)."""
        with self._text_lock:
            if self._text_pending is not None:
                self.gui_time.content, self._text_pending = self._text_pending, None
                self._text_time = time.monotonic()

    def _update_scene(self, key: tuple, a: FrameAnalysis, camera: GroundCamera, driver) -> None:
        self.scene.update(camera, a.frame, a.mask_frame, a.prediction, driver)
        self._scene_key, self._scene_time = key, time.monotonic()

    def _class1_for(self, req: CurveRequest, res, a: FrameAnalysis, s: ViewState):
        """Class 1 of the frame: from the curves' result when it is there (no extra cost), else
        computed here, but only once a shift is asked for (the grey dilation is not free)."""
        if res is not None and not isinstance(res, str):
            return res.class1_mask
        if req != self._class1_key:
            if not (s.class1_shift or s.class2_shift or s.whole_shift):
                return None
            self._class1 = class1_of(a.mask_frame, a.roi, req.threshold, req.dilation_px)
            self._class1_key = req
        return self._class1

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
        class1 = self._class1_for(req, res, a, s)
        if class1 is None:  # no shift asked for and no curves yet: the plain network input
            img, outline = a.roi_rgb, None
        else:
            img, outline = shifted_test_image(
                a.frame, class1, a.roi, s.class1_shift, s.class2_shift, s.whole_shift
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
        if self._closed.is_set():
            return
        self.gui_shift.image = panel
        self.rendered.shift = panel
        self.rendered.shift_steering = steering
        self._shift_key = shift_key


def _first_ns(rec) -> int:
    """Log time of the first frame (timestamps without decoding any image)."""
    return int(rec.timestamps_ns[0]) if len(rec) else 0
