"""Summaries of VisualBackProp masks: mass, centroid, spread, share per ROI region, and agreement.

A mask (H, W) over the network input (the ROI) is read as a distribution of attention: its
centroid and spread are the mean and standard deviation of the pixel position weighted by the
mask, in fractions of the ROI (0 = left or top edge, 1 = right or bottom edge, pixel centres at
(i + 0.5) / size). The ROI is cut into a grid of rows x columns (3 x 3 by default: top, middle,
bottom x left, centre, right); a pixel belongs to the cell its centre falls in, and each cell's
share is its part of the mask's mass. A mask with no mass (a dead network) has NaN centroid,
spread and shares. Stability and the agreement of two models' masks are Pearson correlations
(`pilotnet.explain.stability.correlation`).
"""

from __future__ import annotations

import math

import numpy as np

from pilotnet.explain.stability import correlation

ROW_NAMES = {1: ("all",), 2: ("top", "bottom"), 3: ("top", "middle", "bottom")}
COL_NAMES = {1: ("all",), 2: ("left", "right"), 3: ("left", "centre", "right")}


def region_names(rows: int = 3, cols: int = 3) -> list[str]:
    """Column names of the grid's cells, row by row: share_top_left, ..., share_bottom_right."""
    rn = ROW_NAMES.get(rows) or tuple(f"row{i}" for i in range(rows))
    cn = COL_NAMES.get(cols) or tuple(f"col{j}" for j in range(cols))
    return [f"share_{r}_{c}" for r in rn for c in cn]


def cell_of(n_pixels: int, n_cells: int) -> np.ndarray:
    """(n_pixels,) int: the grid cell along one axis that each pixel's centre falls in."""
    centres = (np.arange(n_pixels) + 0.5) / n_pixels
    return np.minimum((centres * n_cells).astype(np.int64), n_cells - 1)


def summary_names(rows: int = 3, cols: int = 3) -> list[str]:
    """The names `mask_summaries` returns, in order."""
    base = ["mask_mean", "centroid_x", "centroid_y", "spread_x", "spread_y"]
    return base + region_names(rows, cols)


def mask_summaries(masks: np.ndarray, rows: int = 3, cols: int = 3) -> dict[str, np.ndarray]:
    """Per mask of (B, H, W): its mean value, centroid, spread and grid shares (float64 (B,) each)."""
    m = np.asarray(masks, np.float64)
    if m.ndim != 3:
        raise ValueError(f"masks must be (B, H, W), not {m.shape}")
    b, h, w = m.shape
    if not (1 <= rows <= h and 1 <= cols <= w):
        raise ValueError(f"a {rows}x{cols} grid does not fit a {h}x{w} mask")
    mass = m.sum((1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(mass > 0, 1.0 / mass, math.nan)
    px, py = m.sum(1) * inv[:, None], m.sum(2) * inv[:, None]  # (B, W), (B, H) marginals
    xs, ys = (np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h
    cx, cy = px @ xs, py @ ys
    var_x = px @ (xs * xs) - cx * cx
    var_y = py @ (ys * ys) - cy * cy
    out = {
        "mask_mean": mass / (h * w),
        "centroid_x": cx,
        "centroid_y": cy,
        "spread_x": np.sqrt(np.maximum(var_x, 0.0)),
        "spread_y": np.sqrt(np.maximum(var_y, 0.0)),
    }
    # A grid cell is a contiguous block of rows and columns: sum each block by reduceat.
    col_starts = np.searchsorted(cell_of(w, cols), np.arange(cols))
    row_starts = np.searchsorted(cell_of(h, rows), np.arange(rows))
    cells = np.add.reduceat(np.add.reduceat(m, col_starts, axis=2), row_starts, axis=1)
    cells = cells * inv[:, None, None]
    for k, name in enumerate(region_names(rows, cols)):
        out[name] = cells[:, k // cols, k % cols]
    return out


def pairwise_correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B,) Pearson correlation of masks a[i] and b[i]; NaN where one is flat."""
    return np.array([correlation(x, y) for x, y in zip(a, b, strict=True)], np.float64)


def mean_abs_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B,) mean |a[i] - b[i]| of two stacks of masks in [0, 1]."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    return np.abs(d).mean(axis=tuple(range(1, d.ndim)))
