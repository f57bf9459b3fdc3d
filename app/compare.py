"""Two models on the same frame (`pilotnet serve --model A --compare B`): is the new checkpoint better here?

The Compare tab shows, for the tab's frame, each model's steering and its mask over the camera
frame, and where the two masks differ: orange where A looks and B does not, purple the other way.
Each model keeps its own crop, input size and output unit (its card), so the masks are compared
on the camera frame, not at network size. The tab's worker draws it only while the frame stays put.
"""

from __future__ import annotations

import copy
import threading

import numpy as np
import torch

from app import draw, monitor
from app.analysis import Analyzer, FrameAnalysis
from app.state import TabState
from pilotnet.errors import PilotNetError
from pilotnet.explain.stability import correlation
from pilotnet.model.preprocess import mask_to_frame

A_COLOUR, B_COLOUR = (255, 150, 0), (192, 128, 255)  # as the timeline draws them


def frame_masks(
    a: FrameAnalysis, b: FrameAnalysis, w: int, h: int
) -> tuple[np.ndarray, np.ndarray]:
    """Both models' masks over the camera frame at display size (w, h), each through its own ROI."""
    return mask_to_frame(a.mask, a.roi, w, h), mask_to_frame(b.mask, b.roi, w, h)


def difference_image(frame: np.ndarray, ma: np.ndarray, mb: np.ndarray) -> np.ndarray:
    """The frame, dimmed, with A-not-B in orange and B-not-A in purple (uint8 (h, w, 3))."""
    d = (ma - mb)[..., None]  # (h, w, 1) in [-1, 1]
    base = frame.astype(np.float32) * 0.45
    out = (
        base
        + np.clip(d, 0, 1) * np.array(A_COLOUR) * 0.9
        + np.clip(-d, 0, 1) * np.array(B_COLOUR) * 0.9
    )
    return np.clip(out, 0, 255).astype(np.uint8)


def compose_compare(
    a: FrameAnalysis, b: FrameAnalysis, labels: tuple[str, str], width: int = monitor.WIDTH
) -> np.ndarray:
    """The Compare panel: both outputs, both masks on the frame, and their difference."""
    h, w = a.frame.shape[:2]
    cw = (width - 8) // 2
    ch = int(round(cw * h / w))
    small = draw.resize(a.frame, cw, ch)
    ma, mb = frame_masks(a, b, cw, ch)
    corr = correlation(ma, mb)
    strip = draw.canvas(74, width)
    draw.text(strip, f"A {monitor.steering_text(a.prediction)}", (10, 22), 0.55, A_COLOUR)
    draw.text(strip, f"B {monitor.steering_text(b.prediction)}", (10, 46), 0.55, B_COLOUR)
    draw.text(
        strip,
        f"A - B {a.prediction - b.prediction:+.4f} 1/m   mask correlation {corr:.2f}",
        (10, 68),
        0.45,
        draw.DIM,
    )
    row = np.concatenate(
        [draw.overlay_mask(small, ma), draw.canvas(ch, 8), draw.overlay_mask(small, mb)], axis=1
    )
    names = np.concatenate(
        [
            monitor.label_bar(f"A: {labels[0]}", cw),
            draw.canvas(24, 8),
            monitor.label_bar(f"B: {labels[1]}", cw),
        ],
        axis=1,
    )
    dh = int(round(width * h / w))
    diff = difference_image(draw.resize(a.frame, width, dh), *frame_masks(a, b, width, dh))
    legend = monitor.label_bar("Where the masks differ: orange A only, purple B only", width)
    parts = [strip, names, row, legend, diff]
    return np.concatenate([p if p.shape[1] == width else _pad(p, width) for p in parts], axis=0)


def _pad(img: np.ndarray, width: int) -> np.ndarray:
    return np.concatenate([img, draw.canvas(img.shape[0], width - img.shape[1])], axis=1)


class CompareView:
    """One tab's Compare panel, drawn in its own thread with its own copies of both models."""

    def __init__(self, tab: TabState, w, model: torch.nn.Module, compare: torch.nn.Module, labels):
        self.tab, self.w, self.labels = tab, w, labels
        self._a = Analyzer(copy.deepcopy(model))
        self._b = Analyzer(copy.deepcopy(compare))
        self._recordings: dict[int, object] = {}
        self._shown: tuple | None = None
        self.image: np.ndarray | None = None
        self._thread = threading.Thread(target=self._run, name="compare", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self.tab.closed.wait(0.25):
            s = self.tab.snapshot()
            if s.playing:
                continue  # the monitor has the cores while playing
            key = (s.recording, s.frame, s.method, s.roi_override)
            if key != self._shown:
                self._draw(s)
                self._shown = key
        for rec in self._recordings.values():
            rec.close()  # type: ignore[attr-defined]

    def _draw(self, s) -> None:
        info = self.tab.info()
        if info is None or info.error:
            return
        try:
            rec = self._recordings.get(s.recording)
            if rec is None:
                from pilotnet.logs.reader import open_recording

                rec = self._recordings[s.recording] = open_recording(info.path)
            image = rec[s.frame].image  # type: ignore[index]
        except PilotNetError as e:
            self.w.compare.image = monitor.placeholder(str(e))
            return
        roi_a = s.roi_override or info.log_roi or self._a.roi
        roi_b = info.log_roi or self._b.roi  # B keeps its own crop unless the log fixes one
        a = self._a.analyse(image, roi_a, s.method)
        b = self._b.analyse(image, roi_b, s.method)
        self.image = compose_compare(a, b, self.labels)
        if not self.tab.closed.is_set():
            self.w.compare.image = self.image
