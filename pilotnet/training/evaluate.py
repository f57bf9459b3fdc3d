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
- Trust checks over many frames (`trust_checks`): every measure of `pilotnet.explain`'s fidelity,
  deletion, sanity and stability modules for every method, as medians with the 10th and 90th
  percentiles; the data-randomisation test's model is trained on shuffled labels and cached
  (`shuffled_label_model`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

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
    draw: dict | None = None  # a random draw of roads: its seed (`simdrives.random_roads`)
    spread: dict | None = None  # per-road autonomy, the worst, where each intervention was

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
    sizes: TrustSettings | None = None,
    **shift_kwargs,
) -> ShiftSummary:
    """The shift test on each frame, summarised (see the module docstring). `sizes`: the
    dilation and shifts as functions of each frame's ROI width (default: the shift test's)."""
    from pilotnet.explain.shift import resolve_roi, shift_test

    c1, c2, wh = [], [], []
    for f in frames:
        kw = dict(shift_kwargs)
        if sizes is not None:
            kw.update(_size_kwargs(sizes, resolve_roi(model, roi), f))
        r = shift_test(model, f, roi, method=method, **kw)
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


def spread_markdown(c: dict) -> list[str]:
    """The closed loop's spread over roads (`simdrives.road_spread`): the draw, the worst road,
    the roads with interventions and where each intervention was."""
    sp = c.get("spread")
    if not sp:
        return []
    lines = []
    d = c.get("draw")
    if d and "draw_seed" in d:
        lines += [
            f"Random draw {d['draw_seed']} (`--draw-seed {d['draw_seed']}` repeats it), "
            f"{c['roads']} roads of {d['road_m']:g} m, seeds: "
            + ", ".join(str(s) for s in c["seeds"]),
            "",
        ]
    elif d:
        given = ",".join(f"{n}:{s}" for n, s in zip(c["scenarios"], c["seeds"], strict=True))
        lines += [f"{c['roads']} given roads of {d['road_m']:g} m (`--roads {given}`)", ""]
    w = sp["worst_road"]
    lines += [
        "| spread over roads | value |",
        "|---|---|",
        f"| worst road | **{sp['worst_autonomy']:.2f}%** ({w['scenario']}, seed {w['seed']}) |",
        f"| roads with any intervention | {sp['roads_with_interventions']} of {sp['roads']} |",
        f"| roads below 98% | {sp['roads_below_98']} |",
        "",
    ]
    if sp["interventions"]:
        lines += [
            "| intervention: scenario | seed | m along road | road curvature 1/m (radius) "
            "| offset m | heading error deg | lighting (sun elevation) |",
            "|---|---|---|---|---|---|---|",
        ]
        for e in sp["interventions"]:
            k = e["curvature"]
            radius = f"{1 / abs(k):.0f} m" if abs(k) > 1e-6 else "straight"
            lines.append(
                f"| {e['scenario']} | {e['seed']} | {e['s_m']:.0f} | {k:+.4f} ({radius}) | "
                f"{e['offset_m']:+.2f} | {_fmt(e.get('heading_error_deg'), 2)} | "
                f"{e.get('lighting')} ({e.get('sun_elevation_deg')} deg) |"
            )
        lines.append("")
    if sp.get("weakest_response"):
        lines += [
            "Where the model steers back least for a lateral offset (+-0.8 m at 9 places of each "
            "road; 1/m of curvature per m of offset, left +; the share is the model's slope over "
            "the 2 s return label's, 1 as the driver, 0 or less: nothing pulls the car back):",
            "",
            "| weakest response: scenario | seed | lighting | markings | model | label | share "
            "| interventions |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in sp["weakest_response"]:
            lines.append(
                f"| {r['scenario']} | {r['seed']} | {r['lighting']} | {r['markings']} | "
                f"{r['offset_response']:+.4f} | {r['label_response']:+.4f} | {r['share']:.2f} | "
                f"{r['interventions']} |"
            )
        lines.append("")
    return lines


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
        lines += spread_markdown(c)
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


# --- trust checks over many frames -------------------------------------------------------------

# Per-frame values that the trust tables summarise, per method: (key, label) in table order.
TRUST_MEASURES: tuple[tuple[str, str], ...] = (
    ("class1_share", "Class 1 share of the whole image's response"),
    ("class2_share", "Class 2 share"),
    ("class1_size", "Class 1 size (mean change / the whole image's)"),
    ("class2_size", "Class 2 size"),
    ("r2_whole", "R^2 of the whole-image slope"),
    ("r2_class1", "R^2 of the Class 1 slope"),
    ("r2_class2", "R^2 of the Class 2 slope"),
    ("deletion_area", "deletion area, mask order"),
    ("deletion_random_area", "deletion area, random order"),
    ("deletion_ratio", "deletion area / random, per frame"),
    ("insertion_area", "insertion area, mask order"),
    ("insertion_random_area", "insertion area, random order"),
    ("cascade_rank_last", "rank correlation, every layer randomised"),
    ("cascade_ssim_last", "SSIM, every layer randomised"),
    ("cascade_rank_conv", "rank correlation, all convs randomised"),
    ("edge_original", "rank correlation of the mask with the input's Sobel edges"),
    ("edge_random", "the same, all convs randomised"),
    ("blank_original", "rank correlation with the random network's blank-frame mask"),
    ("blank_random", "the same, all convs randomised"),
    ("data_rank", "rank correlation with the shuffled-label model's mask"),
    ("data_ssim", "SSIM with the shuffled-label model's mask"),
    ("stability", "correlation with the next frame's mask"),
    ("stability_compensated", "the same, motion compensated"),
)


@dataclass(frozen=True)
class TrustSample:
    """A sampled frame for the trust checks: the frame, the one after it (stability) and its ROI."""

    image: np.ndarray  # uint8 (H, W, 3) RGB
    following: np.ndarray  # the next frame of the same log
    roi: Roi
    source: str  # "recording.mcap#index"


@dataclass
class TrustSettings:
    """How the trust checks run; the sizes are functions of the ROI width in frame pixels."""

    steps: int = 40  # deletion / insertion steps
    random_orders: int = 3
    seed: int = 0
    dilation: Callable[[int], int] | None = None  # None: the shift test's default for the ROI
    shifts: Callable[[int], Sequence[int]] | None = None

    def to_dict(self) -> dict:
        return {"steps": self.steps, "random_orders": self.random_orders, "seed": self.seed}


def trust_samples(
    recordings: Sequence, n: int, model: nn.Module | None = None
) -> list[TrustSample]:
    """n frames spread evenly over the recordings (by frame count), each with the frame after it.

    ROI: the recording's, else the model's (`model.roi`), else the default: the part of each
    log's frame that its own camera set-up says holds the road."""
    usable = [r for r in recordings if len(r) >= 2]
    sizes = [len(r) - 1 for r in usable]  # the last frame has no successor
    total = sum(sizes)
    if total == 0 or n <= 0:
        return []
    picks = np.unique(np.linspace(0, total - 1, min(n, total)).round().astype(np.int64))
    starts = np.cumsum([0, *sizes])
    out = []
    for p in picks:
        k = int(np.searchsorted(starts, p, side="right") - 1)
        rec, i = usable[k], int(p - starts[k])
        roi = getattr(model, "roi", None) if model is not None else None
        roi = rec.roi or roi or Roi()
        out.append(TrustSample(rec.image(i), rec.image(i + 1), roi, f"{rec.path}#{i}"))
    return out


def _summary(values: Sequence[float]) -> dict:
    """Median, 10th and 90th percentiles of the finite values, their count, and every value."""
    v = np.asarray(values, np.float64)
    ok = v[np.isfinite(v)]
    if ok.size:
        p10, med, p90 = (float(q) for q in np.percentile(ok, [10, 50, 90]))
    else:
        p10 = med = p90 = math.nan
    return {"median": med, "p10": p10, "p90": p90, "frames": int(ok.size), "values": v.tolist()}


def _size_kwargs(st: TrustSettings, roi: Roi, image: np.ndarray) -> dict:
    """shift_test's `shifts` and `dilation_px` for this frame's ROI width (None: the defaults)."""
    from pilotnet.explain.shift import roi_width_px

    width = roi_width_px(roi, image.shape[1], image.shape[0])
    return {
        "shifts": None if st.shifts is None else st.shifts(width),
        "dilation_px": None if st.dilation is None else st.dilation(width),
    }


def _fidelity_values(model: nn.Module, s: TrustSample, mask: np.ndarray, st) -> dict:
    """The response score of one frame's shift test with the method's mask (66x200)."""
    from pilotnet.explain.fidelity import response_score
    from pilotnet.explain.shift import shift_test

    r = shift_test(model, s.image, s.roi, mask=mask, **_size_kwargs(st, s.roi, s.image))
    sc = response_score(r.shifts, r.class1, r.class2, r.whole)
    keys = ("class1_share", "class2_share", "class1_size", "class2_size")
    out = {k: getattr(sc, k) for k in (*keys, "r2_whole", "r2_class1", "r2_class2")}
    return {
        **out,
        "scored": sc.scored,
        "dilation_px": r.dilation_px,
        "max_shift_px": int(abs(r.shifts).max()),
    }


def _deletion_values(model: nn.Module, x: torch.Tensor, mask: np.ndarray, st) -> dict:
    from pilotnet.explain.deletion import deletion_curves

    c = deletion_curves(model, x, mask, st.steps, st.random_orders, st.seed)
    d, dr = c.deletion_area, c.deletion_random_area
    return {
        "deletion_area": d,
        "deletion_random_area": dr,
        "deletion_ratio": d / dr if math.isfinite(dr) and dr != 0 else math.nan,
        "insertion_area": c.insertion_area,
        "insertion_random_area": c.insertion_random_area,
        "deletion_scored": not c.reason,
    }


def _stability_values(masks: np.ndarray, nexts: np.ndarray, x: torch.Tensor, xn: torch.Tensor):
    """Per frame, the correlation of its mask with the next frame's, plain and compensated."""
    from pilotnet.explain.stability import mask_stability

    plain, comp = [], []
    for b in range(len(masks)):
        pair = np.stack([masks[b], nexts[b]])
        ys = torch.stack([x[b, 0], xn[b, 0]]).cpu().numpy()
        plain.append(float(mask_stability(pair)[0]))
        comp.append(float(mask_stability(pair, ys, compensate=True)[0]))
    return plain, comp


def _method_trust(
    model: nn.Module,
    samples: Sequence[TrustSample],
    x: torch.Tensor,
    xn: torch.Tensor,
    method: Method,
    st: TrustSettings,
    shuffled: nn.Module | None,
) -> dict:
    """Every trust measure of one method on every sampled frame: {key: [value per frame]}."""
    from pilotnet.explain.sanity import cascading_randomisation_batch, data_randomisation, masks_of

    masks = masks_of(model, x, method)  # (B, 66, 200)
    rows = [
        {
            **_fidelity_values(model, s, masks[b], st),
            **_deletion_values(model, x[b : b + 1], masks[b], st),
        }
        for b, s in enumerate(samples)
    ]
    values: dict[str, list] = {k: [r[k] for r in rows] for k in rows[0]} if rows else {}
    cascade = cascading_randomisation_batch(model, x, method, st.seed)
    values["cascade_rank_last"] = [float(r.rank_correlation[-1]) for r in cascade]
    values["cascade_ssim_last"] = [float(r.ssim[-1]) for r in cascade]
    values["cascade_rank_conv"] = [r.after_all_conv for r in cascade]
    values["cascade_flagged"] = [r.flagged for r in cascade]
    for key in ("edge_original", "edge_random", "blank_original", "blank_random"):
        values[key] = [getattr(r, key) for r in cascade]
    if shuffled is not None:
        d = data_randomisation(model, shuffled, x, [method])[method]
        values["data_rank"], values["data_ssim"] = d.rank_correlation.tolist(), d.ssim.tolist()
    plain, comp = _stability_values(masks, masks_of(model, xn, method), x, xn)
    values["stability"], values["stability_compensated"] = plain, comp
    return values


def trust_checks(
    model: nn.Module,
    samples: Sequence[TrustSample],
    methods: Sequence[Method] | None = None,
    settings: TrustSettings | None = None,
    shuffled_model: nn.Module | None = None,
) -> dict:
    """The trust measures of every method over the sampled frames, as medians and spreads.

    Returns {"frames", "settings", "sources", "methods": {method: {"measures": {key: summary},
    "no_score": n, "no_deletion_score": n, "flagged": n}}}; every summary holds every frame's
    value. The data-randomisation rows are there only with a `shuffled_model`.
    """
    st = settings or TrustSettings()
    model.eval()
    out: dict = {"frames": len(samples), "settings": st.to_dict(), "methods": {}}
    out["sources"] = [s.source for s in samples]
    if not samples:
        return out
    x = torch.cat([model_input(model, [s.image], s.roi) for s in samples])
    xn = torch.cat([model_input(model, [s.following], s.roi) for s in samples])
    for m in methods or METHODS:
        v = _method_trust(model, samples, x, xn, m, st, shuffled_model)
        out["methods"][m] = {
            "measures": {k: _summary(v[k]) for k, _ in TRUST_MEASURES if k in v},
            "no_score": int(sum(not ok for ok in v["scored"])),
            "no_deletion_score": int(sum(not ok for ok in v["deletion_scored"])),
            "cascade_flagged": int(sum(v["cascade_flagged"])),
            "dilation_px": v["dilation_px"],
            "max_shift_px": v["max_shift_px"],
        }
    return out


def trust_markdown(trust: dict) -> str:
    """The trust tables: one row per measure, one column per method, median (p10 .. p90)."""
    methods = list(trust.get("methods", {}))
    if not methods:
        return ""
    head = f"trust checks over {trust['frames']} frames: median (p10 .. p90) [frames]"
    lines = [head, "", "| measure | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for key, label in TRUST_MEASURES:
        if not any(key in trust["methods"][m]["measures"] for m in methods):
            continue  # not measured (data randomisation without a shuffled-label model)
        cells = []
        for m in methods:
            s = trust["methods"][m]["measures"].get(key)
            cells.append(
                "n/a"
                if s is None or not s["frames"]
                else f"{s['median']:.2f} ({s['p10']:.2f} .. {s['p90']:.2f}) [{s['frames']}]"
            )
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for key, label in (
        ("no_score", "frames with no response score (whole image barely moves the steering)"),
        ("no_deletion_score", "frames with no deletion score (blurring barely moves it)"),
        ("cascade_flagged", "frames whose mask survives randomising every layer (flagged)"),
    ):
        lines.append(
            f"| {label} | " + " | ".join(str(trust["methods"][m][key]) for m in methods) + " |"
        )
    lines.append("")
    return "\n".join(lines)


# --- the shuffled-label model of the data-randomisation test ------------------------------------

SHUFFLED_FORMAT = "pilotnet.shuffled-labels.v1"


@dataclass(frozen=True)
class ShuffledSettings:
    """A quick `pilotnet train --shuffle-labels` run: small enough for a laptop core or two."""

    steps: int = 300
    batch_size: int = 32
    fps: float = 10.0  # frames sampled from the logs, as recorded (no augmentation)
    lr: float = 1e-3
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def shuffled_cache_key(paths: Sequence, fallback_roi: Roi, settings: ShuffledSettings) -> str:
    """What the shuffled-label model depends on, hashed: the logs (path, size, modification
    time), the ROI used where a log has none, the settings and this cache's format."""
    import hashlib
    import os

    files = []
    for p in paths:
        st = os.stat(p)
        files.append([os.path.abspath(p), st.st_size, st.st_mtime_ns])
    blob = {
        "format": SHUFFLED_FORMAT,
        "logs": files,
        "roi": fallback_roi.to_dict(),
        "settings": settings.to_dict(),
    }
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:20]


def _shuffled_samples(paths: Sequence, fallback_roi: Roi, settings: ShuffledSettings):
    """The logs' frames as recorded (10 fps, no augmentation), one SampleSet, and the ROI."""
    from pilotnet.logs.reader import open_recording
    from pilotnet.training.samples import concat, recording_samples

    sets, roi = [], None
    for p in paths:
        with open_recording(p) as rec:
            r = rec.roi or fallback_roi
            roi = roi or r
            sets.append(recording_samples(rec, r, fps=settings.fps, augment_per_frame=0))
    return concat(sets), roi or fallback_roi


def shuffled_label_model(
    paths: Sequence,
    cache_dir: Path,
    fallback_roi: Roi | None = None,
    settings: ShuffledSettings | None = None,
    progress: bool = False,
) -> tuple[nn.Module, Path, bool]:
    """(model, its file, whether it came from the cache) trained on the logs with shuffled labels.

    The model lives in `cache_dir/shuffled-labels-KEY/model.pt` (KEY: `shuffled_cache_key`), a
    checkpoint like any other (weights and plain data, nothing pickled); a file there that does
    not load or names another key is trained again.
    """
    from pilotnet.errors import PilotNetError
    from pilotnet.model.checkpoint import load_checkpoint
    from pilotnet.training.train import TrainConfig, train

    st = settings or ShuffledSettings()
    roi = fallback_roi or Roi()
    key = shuffled_cache_key(paths, roi, st)
    folder = Path(cache_dir) / f"shuffled-labels-{key}"
    path = folder / "model.pt"
    if path.is_file():
        try:
            ck = load_checkpoint(path)
            if ck.provenance.get("cache_key") == key:
                return ck.model.eval(), path, True
        except PilotNetError:
            pass  # a damaged cache file: trained again below
    samples, roi = _shuffled_samples(paths, roi, st)
    if len(samples) == 0:
        raise PilotNetError(f"{paths[0]}: no frames with steering for the shuffled-label model")
    cfg = TrainConfig(
        steps=st.steps,
        batch_size=st.batch_size,
        lr=st.lr,
        seed=st.seed,
        shuffle_labels=True,
        warmup_steps=min(100, max(1, st.steps // 10)),
        eval_every=st.steps,
    )
    prov = {"cache_key": key, "purpose": "data-randomisation test: labels shuffled"}
    empty = samples.subset(np.zeros(0, np.int64))
    res = train(samples, empty, folder, cfg, roi, prov, resume=False, progress=progress)
    return res.model.eval(), path, False
