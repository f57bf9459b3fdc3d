"""The timeline under the Frame slider: steering over the whole log, a measure, and the frames worth a look.

The data comes from the log's analysis table when there is one (`pilotnet analyse`, found beside
the log or in the folders `pilotnet serve --analysis` names), else it is computed in a background
thread shared by all tabs, one log at a time, at most half of one core so the monitor keeps its
pace (`TimelineStore`). Each tab draws it as an SVG (`timeline_svg`); a small script in the page
moves the current-frame marker with the Frame slider and turns a click or a drag on the timeline
into a new value of the Frame slider, which the server checks like any other (`app.inputs`).
Bookmarks are kept beside the log (`<log>.bookmarks.json`), never inside it.
"""

from __future__ import annotations

import atexit
import copy
import json
import threading
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from app.catalog import RecordingInfo
from app.text import html_text
from pilotnet.analysis.timeline import (
    MEASURES,
    TimelineData,
    compute_timeline,
    from_table,
    sample_frames,
    table_beside,
)
from pilotnet.atomic import write_atomically
from pilotnet.errors import PilotNetError
from pilotnet.model.roi import Roi

WIDTH, HEIGHT = 320, 112  # the SVG's own units; the page scales it to the panel's width
STEER_H = 64  # the steering traces' band; the measure's band is below it
BOOKMARK_SUFFIX = ".bookmarks.json"
MAX_BOOKMARKS = 500

TIMELINE_JS = """(() => {
  if (window.__pilotnetTimeline) return;
  window.__pilotnetTimeline = true;
  const frameInput = () => {
    const label = [...document.querySelectorAll("label")].find((l) => l.textContent.trim() === "Frame");
    const row = label && label.closest("div") && label.closest("div").parentElement;
    return row ? row.querySelector("input.mantine-NumberInput-input") : null;
  };
  const setFrame = (value) => {  // as if typed into the Frame box: the server checks it
    const input = frameInput();
    if (!input || input.value === String(value)) return;
    Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set.call(input, String(value));
    input.dispatchEvent(new Event("input", {bubbles: true}));
  };
  const frameAt = (svg, event) => {
    const box = svg.getBoundingClientRect();
    const f = Math.min(1, Math.max(0, (event.clientX - box.left) / Math.max(1, box.width)));
    return Math.round(f * (Number(svg.dataset.total) - 1));
  };
  let dragging = null, last = 0;
  document.addEventListener("pointerdown", (event) => {
    const svg = event.target instanceof Element && event.target.closest("svg[data-pilotnet-timeline]");
    if (!svg) return;
    dragging = svg;
    setFrame(frameAt(svg, event));
    event.preventDefault();
  }, true);
  document.addEventListener("pointermove", (event) => {
    if (!dragging || Date.now() - last < 80) return;  // a drag asks for at most ~12 frames/s
    last = Date.now();
    setFrame(frameAt(dragging, event));
  }, true);
  document.addEventListener("pointerup", (event) => {
    if (dragging) setFrame(frameAt(dragging, event));
    dragging = null;
  }, true);
  setInterval(() => {  // the marker follows the slider without a message from the server
    const input = frameInput();
    for (const svg of document.querySelectorAll("svg[data-pilotnet-timeline]")) {
      const marker = svg.querySelector("[data-marker]");
      const total = Number(svg.dataset.total);
      if (!marker || !input || total < 2) continue;
      const x = (Number(input.value) / (total - 1)) * __WIDTH__;
      marker.setAttribute("x1", x);
      marker.setAttribute("x2", x);
    }
  }, 150);
})();""".replace("__WIDTH__", str(WIDTH))


@dataclass(frozen=True)
class TimelineKey:
    recording: int
    roi: Roi


_STORES: weakref.WeakSet[TimelineStore] = weakref.WeakSet()


@atexit.register
def _stop_all() -> None:
    """Stop and join every store's thread before the interpreter goes: a thread still inside
    torch at exit aborts the process ("terminate called without an active exception")."""
    for store in list(_STORES):
        store.close(wait=5.0)


class TimelineStore:
    """Timelines of the server's logs, shared by every tab: read from tables or computed.

    One background thread computes the logs asked for, in turn, with its own copy of the model.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        folders: Sequence[Path] = (),
        compare: torch.nn.Module | None = None,
    ):
        self._model, self._compare = model, compare
        self.folders = tuple(Path(f) for f in folders)
        self._data: dict[TimelineKey, TimelineData | str] = {}  # str: why there is none
        self._progress: dict[TimelineKey, float] = {}
        self._queue: list[tuple[TimelineKey, RecordingInfo]] = []
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self.changed = threading.Condition(self._lock)  # notified on progress and on results
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        _STORES.add(self)

    def get(self, key: TimelineKey, info: RecordingInfo) -> TimelineData | str | None:
        """The timeline for `key` (or why there is none); None while it is being computed."""
        with self._lock:
            if key in self._data:
                return self._data[key]
        table = table_beside(info.path, self.folders)
        if table is not None:
            try:
                data: TimelineData | str = from_table(table, info.frames)
            except PilotNetError as e:
                data = str(e)
            with self._lock:
                self._data[key] = data
            return data
        self._request(key, info)
        return None

    def progress(self, key: TimelineKey) -> float:
        with self._lock:
            return self._progress.get(key, 0.0)

    def _request(self, key: TimelineKey, info: RecordingInfo) -> None:
        with self._lock:
            if key in self._progress or self._stop.is_set():
                return
            self._progress[key] = 0.0
            self._queue.append((key, info))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="timeline", daemon=True)
                self._thread.start()
        self._wake.set()

    def _run(self) -> None:
        from pilotnet.logs.reader import open_recording

        model = copy.deepcopy(self._model).eval()
        compare = copy.deepcopy(self._compare).eval() if self._compare is not None else None
        while not self._stop.is_set():
            with self._lock:
                job = self._queue.pop(0) if self._queue else None
            if job is None:
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            key, info = job
            data: TimelineData | str | None
            try:
                with open_recording(info.path) as rec:
                    data = self._compute(model, rec, key, compare)
            except PilotNetError as e:
                data = str(e)
            if data is None:
                return  # stopped
            with self.changed:
                self._data[key] = data
                self.changed.notify_all()

    def _compute(self, model, rec, key: TimelineKey, compare=None) -> TimelineData | None:
        def progress(f: float) -> None:
            with self.changed:
                self._progress[key] = f
                self.changed.notify_all()
            # Half of one core at most: wait as long as the batch took.
            self._stop.wait(max(0.0, time.monotonic() - started[0]))
            started[0] = time.monotonic()

        started = [time.monotonic()]
        frames = sample_frames(len(rec))
        return compute_timeline(
            rec, model, key.roi, frames, progress, self._stop.is_set, compare=compare
        )

    def close(self, wait: float = 0.0) -> None:
        """Stop computing; `wait` seconds at most for the thread to finish its batch."""
        self._stop.set()
        self._wake.set()
        if wait and self._thread is not None:
            self._thread.join(wait)


def _points(x: np.ndarray, y: np.ndarray, lo: float, hi: float, top: float, h: float) -> str:
    """SVG polyline points of the finite (x, y), y scaled from [lo, hi] into the band."""
    ok = np.isfinite(y)
    span = hi - lo if hi > lo else 1.0
    ys = top + h - (np.clip(y[ok], lo, hi) - lo) / span * h
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(x[ok], ys, strict=True))


def _range(*arrays: np.ndarray) -> tuple[float, float]:
    vals = np.concatenate([a[np.isfinite(a)] for a in arrays] or [np.zeros(0)])
    if vals.size == 0:
        return 0.0, 1.0
    lo, hi = np.percentile(vals, [1, 99])  # one wild frame does not flatten the rest
    return (float(lo), float(hi)) if hi > lo else (float(lo) - 1, float(hi) + 1)


def timeline_svg(data: TimelineData, measure: str | None) -> str:
    """The timeline as an SVG: model (orange) and driver (blue) 1/r, the measure (grey) below."""
    total = max(2, data.total)
    x = data.frames / (total - 1) * WIDTH
    lo, hi = _range(
        data.model, data.driver, *[v for k, v in data.measures.items() if k == "compare_model"]
    )
    m = max(abs(lo), abs(hi))
    parts = [
        f'<rect x="0" y="0" width="{WIDTH}" height="{HEIGHT}" fill="#1e1e22"/>',
        f'<line x1="0" x2="{WIDTH}" y1="{STEER_H / 2}" y2="{STEER_H / 2}" stroke="#444"/>',
        f'<polyline fill="none" stroke="#3c8cff" stroke-width="1" '
        f'points="{_points(x, data.driver, -m, m, 2, STEER_H - 4)}"/>',
        f'<polyline fill="none" stroke="#ffa500" stroke-width="1" '
        f'points="{_points(x, data.model, -m, m, 2, STEER_H - 4)}"/>',
    ]
    if "compare_model" in data.measures:  # the second model, purple
        parts.append(
            f'<polyline fill="none" stroke="#c080ff" stroke-width="1" '
            f'points="{_points(x, data.measures["compare_model"], -m, m, 2, STEER_H - 4)}"/>'
        )
    if measure and measure in data.measures:
        values = data.measures[measure]
        mlo, mhi = _range(values)
        band = HEIGHT - STEER_H - 4
        parts.append(
            f'<polyline fill="none" stroke="#bbb" stroke-width="1" '
            f'points="{_points(x, values, mlo, mhi, STEER_H + 2, band)}"/>'
        )
    parts.append(
        f'<line data-marker="1" x1="0" x2="0" y1="0" y2="{HEIGHT}" stroke="#5f5" stroke-width="1.5"/>'
    )
    return (
        f'<svg data-pilotnet-timeline="1" data-total="{total}" viewBox="0 0 {WIDTH} {HEIGHT}" '
        f'preserveAspectRatio="none" style="width:100%;height:{HEIGHT}px;cursor:pointer" '
        f'role="img" aria-label="timeline">{"".join(parts)}</svg>'
    )


def timeline_caption(data: TimelineData, measure: str | None) -> str:
    """What the timeline shows, for the line under it (the source names a file: escaped)."""
    what = MEASURES[measure][0] if measure in MEASURES else "no measure"
    return (
        "<small><span style='color:#ffa500'>model</span> and "
        "<span style='color:#3c8cff'>driver</span>"
        + (" and <span style='color:#c080ff'>B</span>" if "compare_model" in data.measures else "")
        + f" 1/r; grey: {what}; {html_text(data.source)}. "
        f"Click or drag to move to a frame.</small>"
    )


# --- bookmarks: beside the log, like the ROI ---------------------------------------------------


def bookmarks_path(log: Path) -> Path:
    return log.with_name(log.name + BOOKMARK_SUFFIX)


def read_bookmarks(log: Path) -> list[int]:
    """The frames bookmarked for `log` (sorted); PilotNetError naming a damaged sidecar."""
    side = bookmarks_path(log)
    if not side.exists():
        return []
    try:
        data = json.loads(side.read_text(encoding="utf-8"))
        frames = data["frames"]
        if not (isinstance(frames, list) and all(isinstance(f, int) for f in frames)):
            raise ValueError("'frames' is not a list of frame numbers")
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as e:
        raise PilotNetError(f"{side}: not a bookmarks file ({e})") from None
    return sorted(set(frames))[:MAX_BOOKMARKS]


def write_bookmarks(log: Path, frames: Sequence[int]) -> Path:
    """Write the bookmarks sidecar atomically; the log itself is never touched."""
    kept = sorted(set(int(f) for f in frames))[:MAX_BOOKMARKS]
    text = json.dumps({"log": log.name, "frames": kept}, indent=1)
    return write_atomically(bookmarks_path(log), lambda tmp: tmp.write_text(text, "utf-8"))
