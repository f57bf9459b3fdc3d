"""Temporal stability of saliency masks: how much a method's mask flickers between frames of a log.

Consecutive frames of a drive differ little, so an explanation of the same network should differ
little too; users of other viewers complain of masks that jump. The stability of frame t is the
Pearson correlation between the masks of frames t-1 and t (1 = the same pattern).

Part of the change between two frames is the scene moving, not the explanation: the car turns,
and the whole view slides sideways. With `compensate=True` the previous mask is first moved by the
translation between the two network inputs (phase correlation of their Y planes, OpenCV's
`phaseCorrelate`), so what remains is the mask's own change. Pixels that the shift brings in from
outside the image are left out of the correlation.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def correlation(a: np.ndarray, b: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Pearson correlation of two masks over `valid` pixels (all by default); NaN if one is flat."""
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if valid is not None:
        x, y = x[valid], y[valid]
    x, y = x.ravel() - x.mean(), y.ravel() - y.mean()
    denom = math.sqrt(float((x * x).sum() * (y * y).sum()))
    return float((x * y).sum() / denom) if denom > 0 else math.nan


def frame_motion(prev_y: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(dx, dy) in pixels that moves `prev_y` onto `y` (phase correlation, Hann-windowed)."""
    a, b = np.asarray(prev_y, np.float64), np.asarray(y, np.float64)
    window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_64F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, window)
    return float(dx), float(dy)


def shifted(mask: np.ndarray, dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
    """`mask` moved by (dx, dy) pixels (bilinear), and where it has values (not brought in)."""
    h, w = mask.shape
    m = np.array([[1, 0, dx], [0, 1, dy]], np.float64)
    moved = cv2.warpAffine(mask.astype(np.float64), m, (w, h), flags=cv2.INTER_LINEAR)
    inside = cv2.warpAffine(np.ones((h, w), np.float64), m, (w, h), flags=cv2.INTER_LINEAR) > 0.999
    return np.asarray(moved), inside


def mask_stability(
    masks: np.ndarray, frames_y: np.ndarray | None = None, compensate: bool = False
) -> np.ndarray:
    """(T-1,) correlation of each mask with the one before it; `masks` is (T, H, W).

    `compensate=True` needs the frames' Y planes `frames_y` (T, H, W) of the network inputs and
    moves each previous mask by the motion between the two frames before comparing.
    """
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise ValueError(f"masks must be (T, H, W), not {masks.shape}")
    if compensate and (frames_y is None or np.shape(frames_y) != masks.shape):
        raise ValueError("compensate=True needs the frames' Y planes, shaped like the masks")
    out = np.empty(max(len(masks) - 1, 0))
    for t in range(1, len(masks)):
        prev, valid = masks[t - 1], None
        if compensate:
            assert frames_y is not None
            dx, dy = frame_motion(frames_y[t - 1], frames_y[t])
            prev, valid = shifted(prev, dx, dy)
        out[t - 1] = correlation(prev, masks[t], valid)
    return out
