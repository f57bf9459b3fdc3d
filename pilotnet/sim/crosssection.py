"""The road's cross-section as lookup tables: colour, texture strength and class as a function of d.

Away from dashes and crosswalks the ground's look depends only on the lateral coordinate d. A fine
master profile (1 mm samples) is painted once per world; then, for every image row, it is box
filtered over that row's pixel footprint on the ground and resampled at half the footprint. A
ground pixel's colour is then one table lookup (anti-aliased by construction), which is what keeps
the renderer fast. Dashed lines get a second table (dashes painted) blended in by the dash pattern.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pilotnet.sim.labels import Label
from pilotnet.sim.world import RoadStyle

MASTER_RES_M = 0.001
MARGIN_M = 4.0  # table reach beyond the widest view of a row, for offsets of the car
CURVE_RADIUS_M = 40.0  # and for the road bending away: the sagitta x^2 / 2R of the sharpest curve


@dataclass
class RowTables:
    """Per-row tables, concatenated: row r's samples start at `start[r]`, spacing `res[r]` from `d0[r]`."""

    rgba: np.ndarray  # (n,) uint32 packed R, G, B and texture strength (A), dashes not painted
    rgba_dash: np.ndarray  # (n,) uint32, dashes painted
    label: np.ndarray  # (n,) uint8 class, dashes not painted
    label_dash: np.ndarray  # (n,) uint8 class, dashes painted
    near_dash: np.ndarray  # (n,) bool: the two versions differ here
    start: np.ndarray  # (rows,) int64
    count: np.ndarray  # (rows,) int64
    d0: np.ndarray  # (rows,) float32
    inv_res: np.ndarray  # (rows,) float32


def master_profile(style: RoadStyle, colors: dict, d_lo: float, d_hi: float, dashes: bool):
    """(d samples, (n, 4) float RGB + texture strength, (n,) labels) of the undisturbed cross-section."""
    d = np.arange(d_lo, d_hi, MASTER_RES_M)
    val = np.empty((len(d), 4), np.float32)
    val[:, :3] = colors["terrain"]
    val[:, 3] = 0.16
    lab = np.full(len(d), int(Label.OTHER), np.uint8)

    def paint(lo, hi, rgb, tex, label=None):
        m = (d >= lo) & (d < hi)
        val[m, :3] = rgb
        val[m, 3] = tex
        if label is not None:
            lab[m] = int(label)

    re, le, ew, sw = style.right_edge, style.left_edge, style.edge_width_m, style.sidewalk_m
    if style.edge in ("curb", "gravel"):
        edge_col = colors["curb"] if style.edge == "curb" else colors["gravel"]
        tex = 0.05 if style.edge == "curb" else 0.22
        if sw > 0:
            paint(re - ew - sw, re - ew, colors["sidewalk"], 0.05)
            paint(le + ew, le + ew + sw, colors["sidewalk"], 0.05)
        paint(re - ew, re, edge_col, tex, Label.ROAD_EDGE)
        paint(le, le + ew, edge_col, tex, Label.ROAD_EDGE)
        if style.edge == "curb":
            # The curb's vertical face, seen nearly edge-on: a thin darker line on the road side.
            face = np.asarray(edge_col, np.float32) * 0.6
            paint(re - 0.05, re, face, 0.02, Label.ROAD_EDGE)
            paint(le, le + 0.05, face, 0.02, Label.ROAD_EDGE)
    paint(re, le, colors["asphalt"], 0.06, Label.ROAD)
    if style.edge == "grass":
        # Labelled band where asphalt meets grass; colours stay as painted.
        band = 0.5 * ew
        for e in (re, le):
            lab[(d >= e - band) & (d < e + band)] = int(Label.ROAD_EDGE)
    for m in style.markings:
        if m.style == "dashed" and not dashes:
            continue
        offsets = (-0.11, 0.11) if m.style == "double" else (0.0,)
        for off in offsets:
            paint(
                m.d + off - m.width / 2,
                m.d + off + m.width / 2,
                colors["marking"][m.color],
                0.03,
                Label.LANE_MARKING,
            )
    return d, val, lab


def _pack(val: np.ndarray) -> np.ndarray:
    """(n, 4) float 0..255 (A: texture strength 0..0.4 mapped to 0..255) -> (n,) uint32 little-endian RGBA."""
    q = np.empty((len(val), 4), np.uint8)
    q[:, :3] = np.clip(np.rint(val[:, :3]), 0, 255)
    q[:, 3] = np.clip(np.rint(val[:, 3] * (255 / 0.4)), 0, 255)
    return q.view(np.uint32).ravel()


TEX_SCALE = 0.4 / 255  # A byte -> texture strength


def row_tables(
    style: RoadStyle, colors: dict, rows_x: np.ndarray, w_lat: np.ndarray, half_fov: float
) -> RowTables:
    """Box-filtered, resampled cross-section tables for ground rows at forward distances rows_x."""
    reach = float(np.max(rows_x)) * np.tan(half_fov) * 1.15 + MARGIN_M
    d_lo = min(style.right_edge, 0.0) - reach - 1.0
    d_hi = max(style.left_edge, 0.0) + reach + 1.0
    # Sample positions of every row, concatenated: spacing half the row's footprint.
    w = np.maximum(np.asarray(w_lat, np.float64), 2 * MASTER_RES_M)
    res = w / 2
    x = np.asarray(rows_x, np.float64)
    r = x * np.tan(half_fov) * 1.15 + MARGIN_M + x**2 / (2 * CURVE_RADIUS_M)
    lo = np.maximum(d_lo + w, min(style.right_edge, 0.0) - r)
    hi = np.minimum(d_hi - w, max(style.left_edge, 0.0) + r)
    count = (np.floor((hi - lo) / res) + 1).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    row = np.repeat(np.arange(len(count)), count)  # (n,) row of each sample
    ds = lo[row] + res[row] * (np.arange(count.sum()) - start[row])
    half = w[row] / 2
    tables = {}
    has_dashes = any(m.style == "dashed" for m in style.markings)
    for dashes in (False, True) if has_dashes else (False,):
        d, val, lab = master_profile(style, colors, d_lo, d_hi, dashes)
        # integ[k] = integral of the profile from d[0] to d[0] + k * res (exact for the samples).
        integ = np.concatenate(
            [np.zeros((1, 4)), np.cumsum(val, 0, dtype=np.float64) * MASTER_RES_M]
        )

        def at(x, integ=integ, d0=d[0]):
            f = (x - d0) / MASTER_RES_M
            np.clip(f, 0, len(integ) - 1.000001, out=f)
            i = f.astype(np.int64)
            frac = (f - i)[:, None]
            # take() gathers whole rows several times faster than integ[i]; the same numbers.
            lo = integ.take(i, axis=0)
            lo *= 1 - frac
            hi = integ.take(i + 1, axis=0)
            hi *= frac
            lo += hi
            return lo  # (n, 4)

        mean = (at(ds + half) - at(ds - half)) / (2 * half)[:, None]
        k = np.clip(np.rint((ds - d[0]) / MASTER_RES_M).astype(np.int64), 0, len(d) - 1)
        tables[dashes] = (_pack(mean), lab[k])
    tables.setdefault(True, tables[False])  # no dashes: both versions are the same
    rgba_a, rgba_b = tables[False][0], tables[True][0]
    return RowTables(
        rgba=rgba_a,
        rgba_dash=rgba_b,
        label=tables[False][1],
        label_dash=tables[True][1],
        near_dash=rgba_a != rgba_b,
        start=start.astype(np.int64),
        count=count,
        d0=lo.astype(np.float32),
        inv_res=(1 / res).astype(np.float32),
    )
