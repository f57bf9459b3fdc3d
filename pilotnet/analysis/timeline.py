"""A whole log at a glance: the model's and the driver's steering and one measure per sampled frame.

The explorer's timeline reads it from the analysis table that `pilotnet analyse` wrote (one row per
analysed frame), or computes a sampled one itself (`compute_timeline`: every k-th frame so that a
log of any length costs at most `max_points` network passes). `top_events` turns a measure into
the frames worth a look: the largest values, with neighbouring frames merged into one event.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pilotnet.errors import PilotNetError

# The measures a timeline can plot, by column name of the analysis table, with their labels. The
# sign of each says which end is worth a look: +1 the largest values, -1 the smallest.
MEASURES: dict[str, tuple[str, int]] = {
    "abs_error": ("|model - driver| (1/m)", +1),
    "stability": ("mask stability (correlation with the previous frame)", -1),
    "centroid_x": ("mask centroid across the ROI (0 left, 1 right)", +1),
    "deletion_area": ("deletion area (steering moved as salient pixels go)", -1),
    "models_mask_mean_abs_difference": ("difference of the two models' masks", +1),
    "models_output_difference": ("difference of the two models' outputs (1/m)", +1),
}
MAX_POINTS = 600  # network passes a computed timeline may cost, whatever the log's length


@dataclass
class TimelineData:
    """Per sampled frame: its number, the model's and the driver's 1/r, and the measures."""

    frames: np.ndarray  # int64 (M,) frame numbers, increasing
    total: int  # frames in the log
    model: np.ndarray  # float64 (M,) 1/m; NaN where the frame could not be read
    driver: np.ndarray  # float64 (M,) 1/m; NaN where the log has no steering
    measures: dict[str, np.ndarray] = field(default_factory=dict)  # name -> float64 (M,)
    source: str = ""

    def __post_init__(self) -> None:
        err = self.model - self.driver
        self.measures.setdefault("abs_error", np.abs(err))

    def available(self) -> list[str]:
        """The measures it has values for, in MEASURES order."""
        return [m for m in MEASURES if m in self.measures and np.isfinite(self.measures[m]).any()]


def table_beside(log: Path, folders: Sequence[Path] = ()) -> Path | None:
    """The analysis table of `log`, as `pilotnet analyse` names it (`<log stem>.parquet`), in one
    of `folders`, else beside the log."""
    for folder in (*folders, log.parent):
        candidate = Path(folder) / f"{log.stem}.parquet"
        if candidate.is_file():
            return candidate
    return None


def from_table(path: Path, total: int) -> TimelineData:
    """A timeline from an analysis table (`pilotnet analyse`); PilotNetError naming the file."""
    try:
        import pyarrow.parquet as pq

        table = pq.read_table(path)
    except ImportError:
        raise PilotNetError(f"{path}: reading analysis tables needs pyarrow") from None
    except Exception as e:  # pyarrow's errors for a damaged or foreign file
        raise PilotNetError(f"{path}: not a readable Parquet table ({e})") from None
    names = set(table.column_names)
    missing = {"frame", "steering_model", "steering_driver"} - names
    if missing:
        raise PilotNetError(f"{path}: not an analysis table (no {', '.join(sorted(missing))})")
    frames = np.asarray(table.column("frame").to_numpy(), np.int64)
    order = np.argsort(frames, kind="stable")

    def col(name: str) -> np.ndarray:
        return np.asarray(table.column(name).to_numpy(zero_copy_only=False), np.float64)[order]

    measures = {m: col(m) for m in MEASURES if m in names}
    if "compare_steering_model" in names:  # `pilotnet analyse --compare`
        measures["compare_model"] = col("compare_steering_model")
    return TimelineData(
        frames[order],
        total,
        col("steering_model"),
        col("steering_driver"),
        measures,
        f"analysis table {path.name}",
    )


def sample_frames(total: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Every k-th frame, k the smallest stride that keeps to `max_points`."""
    stride = max(1, math.ceil(total / max_points))
    return np.arange(0, total, stride, dtype=np.int64)


def mask_centroid_x(mask: np.ndarray) -> float:
    """Where across the ROI the mask's mass lies: 0 the left edge, 1 the right; NaN if empty."""
    col = mask.sum(0)  # (W,)
    mass = float(col.sum())
    if mass <= 0:
        return math.nan
    xs = (np.arange(mask.shape[1]) + 0.5) / mask.shape[1]
    return float(col @ xs / mass)


def compute_timeline(
    rec,
    model: torch.nn.Module,
    roi,
    frames: np.ndarray,
    progress: Callable[[float], None] = lambda _f: None,
    stop: Callable[[], bool] = lambda: False,
    batch: int = 16,
    compare: torch.nn.Module | None = None,
) -> TimelineData | None:
    """Model output, driver steering, mask centroid and stability on `frames` of `rec`.

    Stability is the correlation of each sampled frame's VisualBackProp mask with the previous
    sampled frame's (consecutive frames when every frame is sampled). With `compare`, a second
    model (on its own crop): its output, the two outputs' difference and the mean absolute
    difference of the two masks over the camera frame. None when `stop()` said so.
    """
    from pilotnet.explain.stability import correlation
    from pilotnet.explain.visualbackprop import visual_backprop
    from pilotnet.model.steering import model_input

    n = len(frames)
    keys = ("model", "driver", "centroid_x", "stability", "compare", "mask_difference")
    out = {k: np.full(n, np.nan) for k in keys}
    prev: np.ndarray | None = None
    for start in range(0, n, batch):
        if stop():
            return None
        idx = frames[start : start + batch]
        images, rows = [], []
        for j, f in enumerate(idx):
            try:
                frame = rec[int(f)]
            except PilotNetError:
                prev = None  # a frame that cannot be read stays NaN, and breaks the stability
                continue
            images.append(frame.image)
            rows.append(start + j)
            out["driver"][start + j] = np.nan if frame.steering is None else frame.steering
        if images:
            with torch.no_grad():
                vbp = visual_backprop(model, model_input(model, images, roi))
            masks = vbp.mask[:, 0].numpy()  # (B, h, w)
            for r, mask, y in zip(rows, masks, vbp.output[:, 0].numpy(), strict=True):
                out["model"][r], out["centroid_x"][r] = float(y), mask_centroid_x(mask)
                if prev is not None and r > 0 and np.isfinite(out["model"][r - 1]):
                    out["stability"][r] = correlation(prev, mask)
                prev = mask
            if compare is not None:
                _compare_batch(out, rows, images, masks, roi, compare)
        progress(min(1.0, (start + batch) / n))
    measures = {"centroid_x": out["centroid_x"], "stability": out["stability"]}
    if compare is not None:
        measures["compare_model"] = out["compare"]
        measures["models_output_difference"] = out["model"] - out["compare"]
        measures["models_mask_mean_abs_difference"] = out["mask_difference"]
    stride = int(frames[1] - frames[0]) if n > 1 else 1
    what = "every frame" if stride == 1 else f"every {stride}th frame"
    return TimelineData(
        frames, len(rec), out["model"], out["driver"], measures, f"computed, {what}"
    )


def _compare_batch(out: dict, rows: list[int], images, masks: np.ndarray, roi, compare) -> None:
    """The second model's outputs and mask differences for one batch, into `out`."""
    from pilotnet.explain.visualbackprop import visual_backprop
    from pilotnet.model.preprocess import mask_to_frame
    from pilotnet.model.steering import model_input

    roi_b = getattr(compare, "roi", None) or roi
    with torch.no_grad():
        vbp = visual_backprop(compare, model_input(compare, images, roi_b))
    h, w = images[0].shape[:2]
    sw, sh = 128, max(1, round(128 * h / w))  # the frame, small: both masks on the same grid
    for r, ma, mb, y in zip(
        rows, masks, vbp.mask[:, 0].numpy(), vbp.output[:, 0].numpy(), strict=True
    ):
        out["compare"][r] = float(y)
        fa, fb = mask_to_frame(ma, roi, sw, sh), mask_to_frame(mb, roi_b, sw, sh)
        out["mask_difference"][r] = float(np.abs(fa - fb).mean())


@dataclass(frozen=True)
class Event:
    """A stretch of frames worth a look: where the measure peaks, and its value there."""

    frame: int
    first: int
    last: int
    value: float


def top_events(
    frames: np.ndarray, values: np.ndarray, k: int = 5, gap: int = 10, sign: int = +1
) -> list[Event]:
    """The `k` strongest events of a measure (its largest values for sign +1, smallest for -1).

    The candidates are the 5k most extreme samples that are beyond the measure's median;
    candidates less than `gap` frames apart, in frame order, form one event, shown at its peak.
    """
    ok = np.isfinite(values)
    if not ok.any():
        return []
    f, v, raw = frames[ok], values[ok] * sign, values[ok]
    order = np.argsort(-v, kind="stable")[: 5 * k]
    cand = np.sort(order[v[order] > np.median(v)])
    if cand.size == 0:
        cand = order[:1]
    breaks = np.flatnonzero(np.diff(f[cand]) >= gap) + 1
    events = []
    for group in np.split(cand, breaks):
        peak = group[np.argmax(v[group])]
        events.append(Event(int(f[peak]), int(f[group[0]]), int(f[group[-1]]), float(raw[peak])))
    events.sort(key=lambda e: -e.value * sign)
    return events[:k]
