"""One tab's state: the values its view depends on, what it last showed, and the keys of its caches."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from app.analysis import FrameAnalysis
from app.catalog import RecordingInfo
from app.evidence import shows_signed
from pilotnet.model.roi import Roi
from pilotnet.options import DEFAULT_METHOD, Method


class FrameKey(NamedTuple):
    """What a prepared frame (its analysis and monitor image) depends on; the frame cache's key."""

    recording: int  # index into the catalog
    frame: int
    method: Method
    roi: Roi
    signed: bool = False  # the monitor shows signed evidence (a gradient method only)

    def magnitude(self) -> FrameKey:
        """The same frame as the magnitude mask shows it: what the shift test and the trust
        checks depend on (they use the magnitude mask whichever overlay the monitor shows)."""
        return self._replace(signed=False)


class CameraKey(NamedTuple):
    """A recording's ground camera at one frame size."""

    recording: int
    width: int
    height: int


@dataclass
class ViewState:
    """Everything one tab's view depends on; copied as a snapshot by the render worker."""

    recording: int = 0  # index into the catalog
    frame: int = 0
    method: Method = DEFAULT_METHOD
    playing: bool = False
    fps: float = 10.0
    class1_shift: int = 0  # frame pixels
    class2_shift: int = 0
    whole_shift: int = 0
    auto_threshold: bool = True  # the library's default: Class 1 covers a fixed share of the ROI
    threshold: float = 0.5
    dilation_px: int = 30  # frame pixels; follows the ROI's width (`Controls.follow_roi_width`)
    layer_step: int = 5
    signed: bool = False  # signed evidence instead of magnitude, for the gradient methods
    trust_open: bool = False  # the Trust tab is open: its checks are computed
    roi_override: Roi | None = None  # the user's ROI for a log that carries none


@dataclass
class Rendered:
    """What the workers last pushed: kept for the exports and for the tests."""

    monitor: np.ndarray | None = None
    layers: np.ndarray | None = None
    shift: np.ndarray | None = None
    shift_steering: float | None = None
    trust: np.ndarray | None = None
    trust_text: str = ""
    prediction: float | None = None
    analysis: FrameAnalysis | None = None
    key: FrameKey | None = None  # of `analysis`
    state: ViewState | None = None
    renders: int = 0
    error: str | None = None


def view_key(s: ViewState, roi: Roi, frame: int | None = None) -> FrameKey:
    """The key of what state `s` shows of `frame` (default: its own) under `roi`."""
    index = s.frame if frame is None else frame
    return FrameKey(s.recording, index, s.method, roi, shows_signed(s.method, s.signed))


class TabState:
    """The tab's `ViewState` behind a lock, when it last changed, and the events that wake and
    stop its workers. Callbacks write here; workers read snapshots."""

    def __init__(self, catalog: Sequence[RecordingInfo]):
        self.catalog = catalog
        first_ok = next((i for i, r in enumerate(catalog) if not r.error), 0)
        self._state = ViewState(recording=first_ok)
        self._lock = threading.Lock()
        self.changed_at = time.monotonic()
        self.dirty = threading.Event()  # wakes the monitor's worker
        self.closed = threading.Event()  # set once when the tab goes away

    def update(self, **changes) -> None:
        """Apply GUI changes to the state and wake the worker; nothing heavy runs here."""
        with self._lock:
            for k, v in changes.items():
                setattr(self._state, k, v)
            self.changed_at = time.monotonic()
        self.dirty.set()

    def snapshot(self) -> ViewState:
        with self._lock:
            return dataclasses.replace(self._state)

    def snapshot_timed(self) -> tuple[ViewState, float]:
        """The state and when it last changed, read together."""
        with self._lock:
            return dataclasses.replace(self._state), self.changed_at

    def info(self) -> RecordingInfo | None:
        """The catalog entry of the selected recording."""
        i = self.snapshot().recording
        return self.catalog[i] if 0 <= i < len(self.catalog) else None

    def frame_count(self) -> int:
        info = self.info()
        return info.frames if info is not None else 0
