"""The shift-test panel's computations: the test image at the sliders' shifts, and the curves.

The curves (three classes x 21 shifts through the model, with inpainting) take a second or more
on a CPU, so a `CurveWorker` per tab computes them in the background for the latest request only;
the render worker keeps answering the sliders meanwhile and draws the curves when they arrive.
The workers share one `CurveStore`: curves any tab has computed, or is computing, are not
computed again (every new tab opens on the same first frame).
"""

from __future__ import annotations

import copy
import threading
import traceback
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import cv2
import numpy as np
import torch

from app.analysis import FrameAnalysis
from app.lrucache import LruCache
from app.state import FrameKey
from app.threads import run_in_background_priority
from pilotnet.explain.shift import (
    DEFAULT_SHIFTS,
    ShiftTestResult,
    salient_classes,
    shift_region,
    shift_test,
    translate,
)
from pilotnet.model.preprocess import PILOTNET_SIZE, Roi, crop_resize, roi_to_network_input
from pilotnet.model.steering import input_spec
from pilotnet.options import DILATION_FRACTION, SHIFT_FRACTION, Fill, Method, px_of_roi

SHIFT_STEPS = 21  # points of each curve, as DEFAULT_SHIFTS has over the paper's +-40 px


@dataclass(frozen=True)
class CurveRequest:
    """What the curves depend on (hashable, so it doubles as the cache key)."""

    key: FrameKey  # the frame, ROI and method
    threshold: float | None  # None: the library's default (a fixed share of the ROI)
    dilation_px: int
    max_shift: int = max(DEFAULT_SHIFTS)  # frame pixels: the curves run over +-max_shift

    @property
    def shifts(self) -> np.ndarray:
        return shift_range(self.max_shift)


def shift_range(max_shift: int, steps: int = SHIFT_STEPS) -> np.ndarray:
    """int shifts from -max_shift to +max_shift in `steps` even steps, 0 among them (as
    DEFAULT_SHIFTS is for 40)."""
    half = np.round(np.linspace(0, max(1, int(max_shift)), steps // 2 + 1)).astype(int)
    return np.unique(np.concatenate([-half, half]))


def roi_width_px(roi: Roi, frame_shape: tuple[int, ...]) -> int:
    """The ROI's width in pixels of a frame of shape (H, W, ...)."""
    x0, _, x1, _ = roi.pixels(frame_shape[1], frame_shape[0])
    return x1 - x0


def frame_sizes(roi_width: int) -> tuple[int, int]:
    """(largest shift, dilation) in frame pixels for an ROI `roi_width` pixels wide: the paper's
    +-40 px and 30 px of its 200-pixel input, as fractions of the width (`pilotnet.options`)."""
    return px_of_roi(SHIFT_FRACTION, roi_width), px_of_roi(DILATION_FRACTION, roi_width)


def curve_request(
    key: FrameKey, a: FrameAnalysis, threshold: float | None, dilation_px: int
) -> CurveRequest:
    """The curves of frame `key` (analysed as `a`): the magnitude mask's, over shifts that
    follow the ROI's width in pixels."""
    max_shift, _ = frame_sizes(roi_width_px(a.roi, a.frame.shape))
    return CurveRequest(key.magnitude(), threshold, dilation_px, max_shift)


CURVE_NAMES = {"class1": "Class 1", "class2": "Class 2", "whole": "whole image"}


def shift_readout(steering: float, current: dict[str, float], value: str) -> tuple[str, bool]:
    """The readout line over the shift plot, and whether it is a combined response.

    With one region shifted the steering lies on that region's curve. With two or more (Class 1
    and Class 2 both moved) it is the response to both moves at once, which none of the
    single-region curves shows: the line says so, and the plot should not put it on them.
    """
    moved = [(k, v) for k, v in current.items() if v]
    if len(moved) < 2:
        return f"steering at this shift: {value}", False
    if {k for k, _ in moved} == {"class1", "class2"}:
        who = "both shifted"
    else:
        who = " and ".join(CURVE_NAMES.get(k, k) for k, _ in moved) + " shifted"
    shifts = ", ".join(f"{CURVE_NAMES.get(k, k)} {v:+.0f}" for k, v in moved)
    return f"{who} ({shifts} px): {value}, on none of the curves", True


def _result_nbytes(res: ShiftTestResult | str) -> int:
    if isinstance(res, str):
        return len(res)
    arrays = (res.shifts, res.class1, res.class2, res.whole, res.class1_mask, res.salient_mask)
    return sum(a.nbytes for a in arrays) + res.mask_frame.nbytes


K = TypeVar("K", bound=Hashable)  # a request: what its result depends on
R = TypeVar("R")  # its result


class CurveStore(Generic[K, R]):
    """Shift-test results (or error messages) by request, shared by the tabs' `CurveWorker`s
    (and in the same way the Trust tab's checks, with other requests and results).

    A worker `claim`s a request before computing it; a second worker asking for the same one
    gets an event to wait on instead, so each request is computed once however many tabs ask.
    """

    def __init__(
        self,
        max_bytes: int = 128 * 10**6,  # about 40 results of 960x540 frames
        nbytes: Callable[[Any], int] = _result_nbytes,  # of a result: what the budget counts
    ):
        self._results = LruCache(max_bytes)
        self._nbytes = nbytes
        self._lock = threading.Lock()
        self._running: dict[K, threading.Event] = {}

    def get(self, req: K) -> R | str | None:
        return self._results.get(req)

    def claim(self, req: K) -> threading.Event | None:
        """None: the caller computes `req` and must `put` it; else an event that is set once the
        result is there (already set when it is)."""
        with self._lock:
            if req in self._results:
                done = threading.Event()
                done.set()
                return done
            if req in self._running:
                return self._running[req]
            self._running[req] = threading.Event()
            return None

    def abandon(self, req: K) -> None:
        """Give up a claimed request without a result: the tabs waiting for it ask again."""
        with self._lock:
            done = self._running.pop(req, None)
        if done is not None:
            done.set()

    def put(self, req: K, res: R | str) -> None:
        with self._lock:
            self._results.put(req, res, self._nbytes(res))
            done = self._running.pop(req, None)
        if done is not None:
            done.set()


def class1_of(
    mask_frame: np.ndarray, roi: Roi, threshold: float | None, dilation_px: int
) -> np.ndarray:
    """bool (H, W) Class 1 of a frame for a threshold (None: the library default) and dilation."""
    h, w = mask_frame.shape
    return salient_classes(mask_frame, roi.pixels(w, h), threshold, dilation_px=dilation_px).class1


def shifted_test_image(
    frame: np.ndarray,
    class1: np.ndarray,
    roi: Roi,
    class1_shift: int,
    class2_shift: int,
    whole_shift: int,
    fill: Fill = "inpaint",
    size: tuple[int, int] = PILOTNET_SIZE,
) -> tuple[np.ndarray, np.ndarray]:
    """The frame with Class 1 moved, then Class 2 moved, then everything moved (frame pixels, x).

    Returns the network-size RGB test image (`size`: (66, 200) for PilotNet, then 3) and Class
    1's outline where it ends up, as a bool mask of `size`. Only a window around the ROI is shifted: nothing else reaches the
    network.
    """
    h, w = frame.shape[:2]
    x0, y0, x1, y1 = roi.pixels(w, h)
    m = max(abs(class1_shift), abs(class2_shift)) + abs(whole_shift) + 4
    wx0, wx1 = max(0, x0 - m), min(w, x1 + m)
    sub = frame[y0:y1, wx0:wx1]
    c1 = class1[y0:y1, wx0:wx1]
    box = (x0 - wx0, 0, x1 - wx0, y1 - y0)
    img = sub
    if class1_shift:
        img = shift_region(img, c1, class1_shift, "x", fill, True, box)
        c1 = translate(c1, class1_shift, "x")[0]
    if class2_shift:
        img = shift_region(img, ~c1, class2_shift, "x", fill, False, box)
    if whole_shift:
        img = shift_region(img, np.ones_like(c1), whole_shift, "x", fill, True, box)
        c1 = translate(c1, whole_shift, "x")[0]
    full = Roi(0, 0, 1, 1)
    crop = np.ascontiguousarray(img[:, box[0] : box[2]])
    outline = np.ascontiguousarray(c1[:, box[0] : box[2]]).astype(np.uint8)
    return crop_resize(crop, full, size), cv2.resize(
        outline, (size[1], size[0]), interpolation=cv2.INTER_NEAREST
    ) > 0


def predict_roi(model: torch.nn.Module, roi_rgb: np.ndarray) -> float:
    """The model's 1/r for a network-size RGB image (the ROI already cropped and resized)."""
    with torch.no_grad():
        return float(model(roi_to_network_input(roi_rgb, input_spec(model).colour))[0, 0])


# A shift test costs a few seconds of CPU: start one only when the frame has stayed put this
# long (stepping through frames never starts one per frame).
DEBOUNCE_S = 1.0


class Closed(Exception):
    """Raised inside a closed worker's model: the work under way is not wanted any more."""


class CurveWorker(Generic[K, R]):
    """Computes `shift_test` for the latest request in a background thread (own model copy).

    Its model stops working once the worker is closed (with its tab): every layer checks first,
    so a shift test, or an export running on this model, ends at its next forward pass.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        on_done: Callable[[], None],
        store: CurveStore[K, R] | None = None,
        compute: Callable[[torch.nn.Module, K, np.ndarray, Roi, Method], R] | None = None,
        what: str = "shift test",
    ):
        """`compute(model, req, frame, roi, method)` does another job in the same way (the Trust
        tab's checks, app.trust): its result, or its error as "`what` failed: ...", is stored."""
        self.model = copy.deepcopy(model).eval()
        self._compute_fn = compute
        self._what = what

        # A plain function, not a bound method: copies of this model (an export's Analyzer)
        # share it rather than deep-copying the worker.
        def check_open(_module, _inputs) -> None:
            if self._closed:
                raise Closed("the tab has closed")

        for layer in self.model.modules():
            layer.register_forward_pre_hook(check_open)
        self._on_done = on_done
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closed = False
        self._pending: tuple[K, np.ndarray, Roi, Method] | None = None
        self.store: CurveStore[K, R] = store or CurveStore()
        self.computed = 0  # requests this worker computed itself (the rest came from the store)
        name = what.replace(" ", "-")
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def get(self, req: K) -> R | str | None:
        """The result (or an error message) for `req`, or None while it is being computed."""
        return self.store.get(req)

    def request(self, req: K, frame: np.ndarray, roi: Roi, method: Method) -> None:
        with self._lock:
            if self.store.get(req) is not None or (self._pending and self._pending[0] == req):
                return
            self._pending = (req, frame, roi, method)
        self._wake.set()

    def cancel(self) -> None:
        """Drop the request still waiting, if any (not wanted now: its tab is hidden)."""
        with self._lock:
            self._pending = None

    def close(self) -> None:
        self._closed = True
        self._wake.set()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the worker's thread to end; whether it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        run_in_background_priority()
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._closed:
                return
            # Debounce: while the user scrubs, each frame's request replaces the last; start only
            # once the request has stayed the same for DEBOUNCE_S, so scrubbing keeps the CPU.
            while self._wake.wait(DEBOUNCE_S):
                self._wake.clear()
                if self._closed:
                    return
            with self._lock:
                job, self._pending = self._pending, None
            if job is None:
                continue
            req, frame, roi, method = job
            elsewhere = self.store.claim(req)
            if elsewhere is not None:  # another tab has it, or is computing it: wait for that
                while not elsewhere.wait(0.25):
                    if self._closed:
                        return
                self._on_done()
                continue
            self._compute(req, frame, roi, method)
            self._on_done()

    def _compute(self, req: K, frame: np.ndarray, roi: Roi, method: Method) -> None:
        """Run the test for `req` and store its result; a test cut short by `close` stores none
        (the tabs waiting for it are released and ask again)."""
        try:
            res: Any
            if self._compute_fn is not None:
                res = self._compute_fn(self.model, req, frame, roi, method)
            else:  # the shift test: its requests are CurveRequests
                res = self._shift_test(req, frame, roi, method)  # type: ignore[arg-type]
        except Closed:
            self.store.abandon(req)
            return
        except BaseException as e:  # shown in the panel instead of the plot
            if not isinstance(e, Exception):
                self.store.put(req, f"{self._what} failed: interrupted")  # waiting tabs go on
                raise
            traceback.print_exc()
            res = f"{self._what} failed: {type(e).__name__}: {e}"
        self.store.put(req, res)
        self.computed += 1

    def _shift_test(
        self, req: CurveRequest, frame: np.ndarray, roi: Roi, method: Method
    ) -> ShiftTestResult:
        return shift_test(
            self.model,
            frame,
            roi,
            shifts=req.shifts,
            threshold=req.threshold,
            dilation_px=req.dilation_px,
            method=method,
        )
