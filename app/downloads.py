"""The tab's Export folder: the monitor and paper figures sent at once, and the video and
analysed log written in a background thread with the progress bar, stopped by its Cancel
button or when the tab closes."""

from __future__ import annotations

import tempfile
import threading
import traceback
from pathlib import Path

import viser

from app import inputs
from app.catalog import RecordingInfo
from app.export import (
    analysed_name,
    export_analysed,
    export_video,
    figure_bytes,
    png_bytes,
    video_name,
)
from app.shiftview import CurveWorker, curve_request
from app.state import Rendered, TabState
from app.threads import run_in_background_priority
from app.widgets import FIGURE_FORMATS, FIGURE_LABELS, Widgets
from pilotnet.options import Method


class ExportCancelled(Exception):
    """Raised from an export's progress callback to stop it."""


class Downloads:
    """What the Export buttons of one tab send to its browser."""

    def __init__(self, tab: TabState, widgets: Widgets, rendered: Rendered, curves: CurveWorker):
        self.tab, self.w, self.rendered, self.curves = tab, widgets, rendered, curves
        self.client = widgets.client
        self._thread: threading.Thread | None = None
        self._cancel = threading.Event()

    def wire(self) -> None:
        w = self.w
        w.export.on_click(lambda event: self.export_monitor(event.client))
        w.fig_export.on_click(lambda event: self.export_paper_figure(event.client))
        w.video.on_click(lambda event: self.start_export("video"))
        w.analysed.on_click(lambda event: self.start_export("analysed"))
        w.cancel.on_click(lambda event: self.cancel())

    def cancel(self) -> None:
        """Stop the running export at its next frame (the tab's close calls it too)."""
        self._cancel.set()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the running export to end; whether none is running now."""
        if self._thread is not None:
            self._thread.join(timeout)
        return self._thread is None or not self._thread.is_alive()

    def export_name(self, kind: str, ext: str) -> str:
        s = self.rendered.state or self.tab.snapshot()
        info = self.tab.info()
        stem = Path(info.name).stem if info else "frame"
        return f"{stem}_frame{s.frame:05d}_{s.method}_{kind}.{ext}"

    def export_monitor(self, client: viser.ClientHandle | None) -> None:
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

    def export_paper_figure(self, client: viser.ClientHandle | None) -> None:
        target = client or self.client
        a, s, key = self.rendered.analysis, self.rendered.state, self.rendered.key
        if a is None or s is None or key is None:  # the key is set with the analysis
            target.add_notification(
                "Nothing to export yet", "The monitor has not rendered.", auto_close_seconds=4
            )
            return
        kind = FIGURE_LABELS.get(inputs.choice(self.w.fig_kind.value, FIGURE_LABELS) or "")
        fmt = inputs.choice(self.w.fig_format.value, FIGURE_FORMATS)
        if kind is None or fmt is None:
            target.add_notification("Nothing exported", "Unknown figure or format.", color="red")
            return
        threshold = None if s.auto_threshold else s.threshold
        req = curve_request(key, a, threshold, s.dilation_px)
        res = self.curves.get(req)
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
                # Not ready yet: computed here with the sizes the tab's curves use.
                shift_kwargs={
                    "shifts": req.shifts,
                    "threshold": req.threshold,
                    "dilation_px": req.dilation_px,
                },
            )
        except Exception as e:
            note.remove()
            target.add_notification("Export failed", f"{type(e).__name__}: {e}", color="red")
            return
        note.remove()
        # The zip holds the figures in one format: its name says which, so one never replaces another.
        name = self.export_name(f"figures_{fmt}" if kind == "all" else kind, ext)
        target.send_file_download(name, data, save_immediately=True)

    def start_export(self, kind: str) -> None:
        """Video or analysed log over the frame range, in a thread, with the progress bar."""
        if self._thread is not None and self._thread.is_alive():
            self.client.add_notification(
                "Export running", "Wait for the current export.", auto_close_seconds=4
            )
            return
        info = self.tab.info()
        if info is None or info.error:
            self.client.add_notification(
                "Nothing to export", "Open a readable recording first.", auto_close_seconds=4
            )
            return
        frames = inputs.index_range(self.w.range.value, info.frames - 1)
        if frames is None:
            self.client.add_notification(
                "Nothing exported", "The frame range is not a range of this log.", color="red"
            )
            return
        lo, hi = frames
        method = self.tab.snapshot().method
        self._cancel.clear()
        self._thread = threading.Thread(
            target=self._run_export, args=(kind, info, lo, hi, method), daemon=True
        )
        self._thread.start()

    def _run_export(self, kind: str, info: RecordingInfo, lo: int, hi: int, method: Method) -> None:
        run_in_background_priority()
        bar = self.w.progress
        bar.value, bar.visible, bar.animated = 0.0, True, True
        self.w.cancel.visible = True

        def progress(done: int, total: int) -> None:
            if self._cancel.is_set() or self.tab.closed.is_set():
                raise ExportCancelled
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
        except ExportCancelled:  # the temporary folder is already gone
            if not self.tab.closed.is_set():
                self.client.add_notification("Export cancelled", name, auto_close_seconds=4)
        except Exception as e:  # reported to the user; the temporary folder is already gone
            traceback.print_exc()
            self.client.add_notification("Export failed", f"{type(e).__name__}: {e}", color="red")
        finally:
            bar.visible = False
            self.w.cancel.visible = False
