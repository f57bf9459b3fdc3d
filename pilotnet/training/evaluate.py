"""Evaluation: open-loop error on logs, the paper's autonomy, the shift test and saliency vs ground truth.

- Open loop: MAE and RMSE of the predicted 1/r against the logged steering, frame by frame.
- Autonomy (PilotNet paper): (1 - interventions * 6 s / elapsed s) * 100, where an intervention is
  counted whenever the car is more than 1 m from the lane centre (and is then put back); the
  closed-loop drive itself lives in `pilotnet.sim` and reports into `ClosedLoopResult`.
- Shift test over many frames (`pilotnet.shift.shift_test` per frame): the Class 1 and Class 2
  slopes relative to the whole-image slope, pooled as mean slope / mean whole slope (robust to
  frames whose whole-image slope is near zero) and as the median of the per-frame ratios.
- Saliency vs ground truth: for each label class, the share of the mask's mass that falls on the
  class divided by the class's share of the ROI area. Above 1: the mask concentrates there. Mass
  and area are pooled over frames before dividing, so a class that is tiny in one frame does not
  dominate the average.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from pilotnet.model.preprocess import Roi, mask_to_frame
from pilotnet.model.steering import model_input
from pilotnet.options import DEFAULT_METHOD, METHODS, Method

INTERVENTION_PENALTY_S = 6.0  # the paper's time charged for each human take-over
INTERVENTION_DISTANCE_M = 1.0  # more than this from the lane centre counts as an intervention


def autonomy(
    interventions: int, elapsed_s: float, penalty_s: float = INTERVENTION_PENALTY_S
) -> float:
    """The PilotNet paper's autonomy in percent: (1 - interventions * 6 s / elapsed s) * 100."""
    if elapsed_s <= 0:
        raise ValueError(f"elapsed time must be positive, got {elapsed_s}")
    return (1.0 - interventions * penalty_s / elapsed_s) * 100.0


@dataclass
class ClosedLoopResult:
    """A closed-loop drive: distance, time, interventions, autonomy and how well it kept the lane."""

    km: float
    elapsed_s: float
    interventions: int
    autonomy: float  # percent
    mean_abs_offset_m: float
    max_abs_offset_m: float
    roads: int  # how many road worlds (seeds) were driven
    seeds: list[int] = field(default_factory=list)
    scenarios: list[str] = field(default_factory=list)
    fps: float = 10.0  # control rate: one camera frame and one steering decision per 1/fps s
    per_road: list[dict] = field(default_factory=list)  # scenario, seed, km, interventions

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class OpenLoopResult:
    """Open-loop errors of 1/r (1/m) over all frames with a logged steering value."""

    mae: float
    rmse: float
    frames: int
    per_recording: dict[str, dict] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def open_loop_errors(predicted: np.ndarray, logged: np.ndarray) -> tuple[float, float, int]:
    """(MAE, RMSE, n) over the frames where the log has a value (NaN = no steering there)."""
    p, y = np.asarray(predicted, np.float64), np.asarray(logged, np.float64)
    ok = ~np.isnan(y)
    if not ok.any():
        return math.nan, math.nan, 0
    e = p[ok] - y[ok]
    return float(np.abs(e).mean()), float(np.sqrt((e**2).mean())), int(ok.sum())


@torch.no_grad()
def predict_frames(
    model: nn.Module, frames: Iterable[np.ndarray], roi: Roi, batch: int = 64
) -> np.ndarray:
    """Model outputs (N,) for RGB frames, preprocessed exactly as in training."""
    model.eval()
    out, buf = [], []
    device = next(model.parameters()).device
    for f in frames:
        buf.append(f)
        if len(buf) == batch:
            out.append(model(model_input(model, buf, roi).to(device)).squeeze(1).cpu().numpy())
            buf = []
    if buf:
        out.append(model(model_input(model, buf, roi).to(device)).squeeze(1).cpu().numpy())
    return np.concatenate(out).astype(np.float64) if out else np.zeros(0)


def open_loop(
    model: nn.Module,
    recordings: Sequence,
    roi: Roi | None = None,
    every: int = 1,
    max_frames: int | None = None,
) -> OpenLoopResult:
    """MAE / RMSE of the model on recordings (`Recording` objects), every `every`-th frame.

    ROI: the given one, else the model's (`model.roi` from its checkpoint), else the recording's.
    """
    preds, logs, per = [], [], {}
    for rec in recordings:
        r = roi or getattr(model, "roi", None) or rec.roi or Roi()
        idx = list(range(0, len(rec), every))[:max_frames]
        steering = np.asarray(rec.steering, np.float64)[idx]
        p = predict_frames(model, (rec.image(i) for i in idx), r)
        mae, rmse, n = open_loop_errors(p, steering)
        per[str(rec.path)] = {"mae": mae, "rmse": rmse, "frames": n}
        preds.append(p)
        logs.append(steering)
    if not preds:
        return OpenLoopResult(math.nan, math.nan, 0)
    mae, rmse, n = open_loop_errors(np.concatenate(preds), np.concatenate(logs))
    return OpenLoopResult(mae, rmse, n, per)


def spread_frames(recordings: Sequence, n: int) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
    """n frames spread evenly over the recordings (by frame count), with their label images or None."""
    sizes = [len(r) for r in recordings]
    total = sum(sizes)
    if total == 0 or n <= 0:
        return [], []
    picks = np.unique(np.linspace(0, total - 1, min(n, total)).round().astype(np.int64))
    starts = np.cumsum([0, *sizes])
    frames, labels = [], []
    for p in picks:
        k = int(np.searchsorted(starts, p, side="right") - 1)
        rec, i = recordings[k], int(p - starts[k])
        frames.append(rec.image(i))
        lab = rec.labels(i) if hasattr(rec, "labels") else None
        labels.append(None if lab is None else (lab if lab.ndim == 2 else lab[..., 0]))
    return frames, labels


# --- saliency against ground truth -------------------------------------------------------------


def mass_and_area(
    mask_frame: np.ndarray, labels: np.ndarray, roi_box: tuple[int, int, int, int], n_classes: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per class, the mask mass and the pixel count inside the ROI: two float (n_classes,) arrays."""
    x0, y0, x1, y1 = roi_box
    m = np.asarray(mask_frame, np.float64)[y0:y1, x0:x1].ravel()
    lab = np.asarray(labels)[y0:y1, x0:x1].ravel().astype(np.int64)
    if m.shape != lab.shape:
        raise ValueError(f"mask {mask_frame.shape} and labels {labels.shape} differ in size")
    lab = np.clip(lab, 0, n_classes - 1)
    return np.bincount(lab, m, n_classes), np.bincount(lab, minlength=n_classes).astype(np.float64)


@dataclass
class SaliencyScore:
    """One method's mass share / area share per class, pooled over frames; NaN where a class is absent."""

    method: str
    ratio: dict[str, float]  # mass share / area share
    mass_share: dict[str, float]
    area_share: dict[str, float]
    frames: int

    def to_dict(self) -> dict:
        return asdict(self)


def score_from_totals(
    method: str, mass: np.ndarray, area: np.ndarray, names: Sequence[str], frames: int
) -> SaliencyScore:
    """Turn pooled per-class mass and area into shares and their ratio."""
    ms = mass / mass.sum() if mass.sum() > 0 else np.full(len(mass), np.nan)
    ar = area / area.sum() if area.sum() > 0 else np.full(len(area), np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(ar > 0, ms / ar, np.nan)
    return SaliencyScore(
        method,
        {n: float(r) for n, r in zip(names, ratio, strict=True)},
        {n: float(v) for n, v in zip(names, ms, strict=True)},
        {n: float(v) for n, v in zip(names, ar, strict=True)},
        frames,
    )


def saliency_vs_labels(
    model: nn.Module,
    frames: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    class_names: Sequence[str],
    roi: Roi | None = None,
    methods: Sequence[Method] | None = None,
    batch: int = 16,
) -> dict[Method, SaliencyScore]:
    """Mass share / area share per label class for each saliency method over frames with labels."""
    from pilotnet.explain.methods import method_spec

    roi = roi or getattr(model, "roi", None) or Roi()
    built = {m: method_spec(m).cls(model) for m in (methods or METHODS)}  # once, for every batch
    n = len(class_names)
    totals = {m: (np.zeros(n), np.zeros(n)) for m in built}
    for start in range(0, len(frames), batch):
        chunk = list(frames[start : start + batch])
        x = model_input(model, chunk, roi)  # (B, 3, 66, 200)
        for m, explainer in built.items():
            masks = explainer.attribute(x).mask[:, 0].detach().cpu().numpy()  # (B, 66, 200)
            for f, mask, lab in zip(chunk, masks, labels[start : start + batch], strict=True):
                h, w = f.shape[:2]
                mf = mask_to_frame(mask, roi, w, h)
                mass, area = mass_and_area(mf, lab, roi.pixels(w, h), n)
                totals[m][0][:] += mass
                totals[m][1][:] += area
    return {m: score_from_totals(m, *totals[m], class_names, len(frames)) for m in built}


# --- shift test over many frames -------------------------------------------------------------


@dataclass
class ShiftSummary:
    """Class 1 / Class 2 slopes relative to the whole image over many frames."""

    class1_rel: float  # mean slope_class1 / mean slope_whole
    class2_rel: float
    class1_rel_median: float  # median of the per-frame ratios
    class2_rel_median: float
    slope_whole: float  # mean whole-image slope, 1/m per frame pixel
    frames: int
    method: str

    def to_dict(self) -> dict:
        return asdict(self)


def summarize_slopes(
    c1: Sequence[float], c2: Sequence[float], whole: Sequence[float], method: str
) -> ShiftSummary:
    """Pool per-frame slopes: ratio of means, and the median of per-frame ratios."""
    a1, a2, wh = (np.asarray(v, np.float64) for v in (c1, c2, whole))
    mw = wh.mean() if len(wh) else math.nan
    ok = np.abs(wh) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = float(np.median(a1[ok] / wh[ok])) if ok.any() else math.nan
        r2 = float(np.median(a2[ok] / wh[ok])) if ok.any() else math.nan
    safe = mw if mw != 0 else math.nan
    return ShiftSummary(
        float(a1.mean() / safe), float(a2.mean() / safe), r1, r2, float(mw), len(wh), method
    )


def shift_summary(
    model: nn.Module,
    frames: Sequence[np.ndarray],
    roi: Roi | None = None,
    method: Method = DEFAULT_METHOD,
    **shift_kwargs,
) -> ShiftSummary:
    """The shift test on each frame, summarised (see the module docstring)."""
    from pilotnet.explain.shift import shift_test

    c1, c2, wh = [], [], []
    for f in frames:
        r = shift_test(model, f, roi, method=method, **shift_kwargs)
        c1.append(r.fidelity.slope_class1)
        c2.append(r.fidelity.slope_class2)
        wh.append(r.fidelity.slope_whole)
    return summarize_slopes(c1, c2, wh, method)


# --- reporting ----------------------------------------------------------------------------------


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e-2 and v != 0 else f"{v:.{digits}f}"
    return str(v)


def results_markdown(results: dict) -> str:
    """The README's results tables from an evaluation's JSON dict (sections present are shown)."""
    lines: list[str] = []
    if "closed_loop" in results:
        c = results["closed_loop"]
        lines += [
            "| closed loop (unseen roads) | value |",
            "|---|---|",
            f"| distance | {c['km']:.1f} km on {c['roads']} roads |",
            f"| time | {c['elapsed_s'] / 60:.1f} min |",
            f"| interventions (> {INTERVENTION_DISTANCE_M:g} m off centre) | {c['interventions']} |",
            f"| autonomy | **{c['autonomy']:.2f}%** (target >= 98%) |",
            f"| mean / max offset | {c['mean_abs_offset_m']:.2f} m / {c['max_abs_offset_m']:.2f} m |",
            "",
        ]
    if "open_loop" in results:
        o = results["open_loop"]
        lines += [
            "| open loop | MAE 1/m | RMSE 1/m | frames |",
            "|---|---|---|---|",
            f"| all recordings | {_fmt(o['mae'], 4)} | {_fmt(o['rmse'], 4)} | {o['frames']} |",
            "",
        ]
    if "shift" in results:
        lines += [
            "| shift test | Class 1 / whole | Class 2 / whole | median per frame (1, 2) | frames |",
            "|---|---|---|---|---|",
        ]
        for s in results["shift"]:
            lines.append(
                f"| {s['method']} | **{_fmt(s['class1_rel'])}** | **{_fmt(s['class2_rel'])}** | "
                f"{_fmt(s['class1_rel_median'])}, {_fmt(s['class2_rel_median'])} | {s['frames']} |"
            )
        lines.append("")
    if "saliency" in results:
        scores = results["saliency"]
        names = list(next(iter(scores.values()))["ratio"].keys()) if scores else []
        lines += [
            "| mass share / area share | " + " | ".join(names) + " |",
            "|---|" + "---|" * len(names),
        ]
        any_score = next(iter(scores.values())) if scores else None
        if any_score:
            lines.append(
                "| *area share of ROI* | "
                + " | ".join(_fmt(any_score["area_share"][n]) for n in names)
                + " |"
            )
        for m, s in scores.items():
            lines.append(f"| {m} | " + " | ".join(_fmt(s["ratio"][n], 2) for n in names) + " |")
        lines.append("")
    return "\n".join(lines)


def to_json(results: dict) -> str:
    """JSON text with NaN written as null (strict JSON readers reject NaN)."""

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(results), indent=2)
