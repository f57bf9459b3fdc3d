"""Report figures for one camera frame, after the paper's Figures 3, 4, 7 and 8, as PNG, SVG or PDF.

Numpy in, matplotlib `Figure` out (no pyplot, so no global state and no GUI backend): build a
figure with one of the `*_figure` functions and write it with `save_figure`, or let
`report_figures` run the analysis and write all four figures plus the Figure 8 data as CSV.
Every file is written to a temporary name and renamed, and an existing file is only replaced
when `overwrite=True`.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from torch import nn

from pilotnet.atomic import temporary_folder_beside, write_atomically
from pilotnet.errors import PilotNetError
from pilotnet.explain.deletion import DeletionCurves
from pilotnet.explain.sanity import RandomisationResult
from pilotnet.explain.shift import (
    DEFAULT_CLASS1_SHARE,
    DEFAULT_DILATION_PX,
    DEFAULT_SHIFTS,
    ShiftTestResult,
    resolve_roi,
    shift_test,
    shifted_images,
)
from pilotnet.explain.visualbackprop import VisualBackPropResult, level_names, visual_backprop
from pilotnet.model.preprocess import Roi, crop_resize
from pilotnet.model.steering import input_size, model_input
from pilotnet.options import DEFAULT_AXIS, DEFAULT_FILL, DEFAULT_METHOD, Axis, Fill, Method

FORMATS = ("png", "svg", "pdf")
NAMES = {
    "mask_creation": "fig3_mask_creation",
    "salient_objects": "fig4_salient_objects",
    "roi_panels": "fig7_roi_panels",
    "steering_vs_shift": "fig8_steering_vs_shift",
}
# The paper's Figure 8 colours: blue Class 1, red Class 2, yellow (orange, readable on white) whole.
CURVE_STYLE = {
    "class1": ("tab:blue", "Class 1 shifted (salient objects)"),
    "class2": ("tab:red", "Class 2 shifted (everything else)"),
    "whole": ("#f0a000", "whole image shifted"),
}
MASK_CMAP = "viridis"
SALIENT_RGB = np.array([0, 255, 0], np.uint8)  # the paper's monitor shows salient pixels in green
DPI = 150


def _tint(
    rgb: np.ndarray, region: np.ndarray, color: np.ndarray, strength: float = 0.6
) -> np.ndarray:
    """uint8 (H, W, 3) with the pixels of bool `region` blended towards `color`."""
    out = rgb.astype(np.float32)
    out[region] = (1 - strength) * out[region] + strength * color
    return out.round().astype(np.uint8)


def _roi_rect(ax, roi: Roi, width: int, height: int, color: str = "lime") -> None:
    x0, y0, x1, y1 = roi.pixels(width, height)
    ax.add_patch(Rectangle((x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False, ec=color, lw=1.5))


def _bare(ax) -> None:
    ax.set_xticks([])
    ax.set_yticks([])


def mask_creation_figure(
    vbp: VisualBackPropResult,
    index: int = 0,
    roi_rgb: np.ndarray | None = None,
    names: Sequence[str] | None = None,
) -> Figure:
    """Figure 3: each level's averaged feature map (left) and intermediate mask (right), top level first.

    The bottom row shows the network's input (the ROI, if `roi_rgb` is given) and the final mask.
    `names` are the levels' names, lowest first (`visualbackprop.level_names`; default conv1...).
    """
    n = len(vbp.averaged)
    if names is None or len(names) != n:
        names = [f"conv{i + 1}" for i in range(n)]
    fig = Figure(figsize=(11, 1.55 * (n + 1) + 0.6), dpi=DPI, layout="constrained")
    axes = fig.subplots(n + 1, 2, squeeze=False)
    fig.suptitle("VisualBackProp mask creation (top conv layer first)", fontsize=12)
    for row, level in enumerate(range(n - 1, -1, -1)):
        for col, (maps, what) in enumerate(
            ((vbp.averaged, "averaged feature maps"), (vbp.intermediate, "intermediate mask"))
        ):
            m = maps[level][index, 0].detach().cpu().numpy()  # (h, w)
            ax = axes[row, col]
            im = ax.imshow(m, cmap=MASK_CMAP, aspect="auto", interpolation="nearest")
            ax.set_title(f"{names[level]} {what} ({m.shape[0]}x{m.shape[1]})", fontsize=9)
            _bare(ax)
            fig.colorbar(im, ax=ax, fraction=0.04, pad=0.01)
    ax = axes[n, 0]
    if roi_rgb is not None:
        ax.imshow(roi_rgb, aspect="auto")
        ax.set_title(f"network input (ROI, {roi_rgb.shape[0]}x{roi_rgb.shape[1]})", fontsize=9)
    else:
        ax.axis("off")
    _bare(ax)
    mask = vbp.mask[index, 0].detach().cpu().numpy()
    im = axes[n, 1].imshow(mask, cmap=MASK_CMAP, vmin=0, vmax=1, aspect="auto")
    axes[n, 1].set_title(f"final mask, normalised ({mask.shape[0]}x{mask.shape[1]})", fontsize=9)
    _bare(axes[n, 1])
    fig.colorbar(im, ax=axes[n, 1], fraction=0.04, pad=0.01)
    return fig


def salient_objects_figure(
    frame: np.ndarray, mask_frame: np.ndarray, roi: Roi, method: str = DEFAULT_METHOD
) -> Figure:
    """Figure 4: the camera frame with its ROI, and the saliency mask laid over the frame."""
    h, w = frame.shape[:2]
    fig = Figure(figsize=(8, 2 * 7.2 * h / w + 0.7), dpi=DPI, layout="constrained")
    top, bottom = fig.subplots(2, 1)
    top.imshow(frame)
    _roi_rect(top, roi, w, h)
    top.set_title("camera frame (green: region of interest fed to the network)", fontsize=10)
    _bare(top)
    bottom.imshow(frame)
    # Opacity follows the mask so weak saliency stays see-through and the road remains visible.
    alpha = np.clip(mask_frame * 2.0, 0.0, 0.9)
    im = bottom.imshow(mask_frame, cmap=MASK_CMAP, vmin=0, vmax=1, alpha=alpha)
    _roi_rect(bottom, roi, w, h)
    bottom.set_title(f"salient objects ({method} mask over the ROI)", fontsize=10)
    _bare(bottom)
    fig.colorbar(im, ax=bottom, fraction=0.03, pad=0.01, label="mask value")
    return fig


def roi_panels_figure(
    frame: np.ndarray, result: ShiftTestResult, shift: int | None = None
) -> Figure:
    """Figure 7: the ROI, its salient regions, the dilated regions (Class 1), a Class 1-shifted image."""
    d = int(result.shifts[np.argmax(np.abs(result.shifts))]) if shift is None else int(shift)
    h, w = frame.shape[:2]
    x0, y0, x1, y1 = result.roi.pixels(w, h)
    shifted = shifted_images(
        frame, result.class1_mask, d, result.axis, result.fill, (x0, y0, x1, y1)
    )
    crop = (slice(y0, y1), slice(x0, x1))
    panels = [
        (frame[crop], "camera image (ROI)"),
        (
            _tint(frame, result.salient_mask, SALIENT_RGB)[crop],
            f"salient regions (mask > {result.threshold:.3f}, {result.method})",
        ),
        (
            _tint(frame, result.class1_mask, SALIENT_RGB, 0.45)[crop],
            f"dilated salient regions = Class 1 ({result.class1_mask[crop].mean():.0%} of the ROI, "
            f"dilation {result.dilation_px} px)",
        ),
        (
            shifted["class1"][crop],
            f"test image: Class 1 shifted by {d:+d} px along {result.axis}, fill: {result.fill}",
        ),
    ]
    ch, cw = y1 - y0, x1 - x0
    fig = Figure(figsize=(8, 4 * 8 * ch / cw + 1.0), dpi=DPI, layout="constrained")
    axes = fig.subplots(4, 1)
    for ax, (img, title) in zip(axes, panels, strict=True):
        ax.imshow(img)
        ax.set_title(title, fontsize=10)
        _bare(ax)
    return fig


def steering_vs_shift_figure(result: ShiftTestResult) -> Figure:
    """Figure 8: steering output against shift for Class 1, Class 2 and the whole image."""
    fig = Figure(figsize=(7.5, 4.6), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    # Plotted as the change from the unshifted frame's output: the curves all pass through 0 at
    # shift 0, and the axis shows readable numbers even when an untrained model barely responds.
    for name, (color, label) in CURVE_STYLE.items():
        delta = np.asarray(getattr(result, name)) - result.output
        ax.plot(result.shifts, delta, "o-", color=color, label=label, ms=3.5, lw=1.8)
    f = result.fidelity
    ax.set_title(
        f"Steering vs shift ({result.method}): Class 1 slope {f.class1_rel:.2f}x, "
        f"Class 2 slope {f.class2_rel:.2f}x the whole image's",
        fontsize=10,
    )
    ax.set_xlabel(f"shift along {result.axis} (camera-frame pixels)")
    ax.set_ylabel(f"steering change from unshifted {result.output:+.4g} (1/m)")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3), useOffset=False)
    ax.axvline(0, color="0.7", lw=0.8, zorder=0)
    ax.axhline(0, color="0.7", lw=0.8, zorder=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    return fig


def _atomic_write(path: Path, write, overwrite: bool) -> Path:
    """Call `write(tmp_path)` and rename the result onto `path` (refusing to replace unless asked)."""
    if path.exists() and not overwrite:
        raise PilotNetError(f"{path}: already exists; pass overwrite (--overwrite) to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    # The temporary keeps the extension: matplotlib picks the format by it.
    return write_atomically(path, write, suffix=path.suffix)


def parse_formats(formats: str | Iterable[str]) -> list[str]:
    """'png,svg' or ['png', 'svg'] -> ['png', 'svg'], checked against FORMATS."""
    items = formats.split(",") if isinstance(formats, str) else list(formats)
    out = [f.strip().lower().lstrip(".") for f in items if f.strip()]
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise ValueError(f"figure formats must be some of {', '.join(FORMATS)}, not {formats!r}")
    return list(dict.fromkeys(out))


def save_figure(
    fig: Figure,
    stem: str | os.PathLike,
    formats: str | Iterable[str] = "png",
    overwrite: bool = False,
) -> list[Path]:
    """Write `fig` as `stem.<format>` for each format; returns the paths written."""
    stem = Path(stem)
    paths = []
    for fmt in parse_formats(formats):
        path = stem.with_name(f"{stem.name}.{fmt}")
        paths.append(_atomic_write(path, lambda t, f=fmt: fig.savefig(t, format=f), overwrite))
    return paths


def shift_csv_text(result: ShiftTestResult) -> str:
    """The Figure 8 data as CSV text: a header, then one row per shift with the three outputs."""
    buf = io.StringIO()
    out = csv.writer(buf, lineterminator="\n")
    out.writerow([f"shift_{result.axis}_px", "class1", "class2", "whole"])
    rows = zip(result.shifts, result.class1, result.class2, result.whole, strict=True)
    for d, *values in rows:
        out.writerow([int(d), *(f"{v:.9g}" for v in values)])
    return buf.getvalue()


def write_shift_csv(
    result: ShiftTestResult, path: str | os.PathLike, overwrite: bool = False
) -> Path:
    """Write `shift_csv_text(result)` to `path` atomically."""
    return _atomic_write(
        Path(path), lambda t: Path(t).write_text(shift_csv_text(result)), overwrite
    )


@dataclass
class ReportFiles:
    """What `report_figures` wrote, and the shift test it plotted."""

    paths: list[Path]
    result: ShiftTestResult


def report_figures(
    model: nn.Module,
    frame: np.ndarray,
    out_dir: str | os.PathLike,
    roi: Roi | None = None,
    method: Method = DEFAULT_METHOD,
    formats: str | Iterable[str] = FORMATS,
    shifts: Iterable[int] = DEFAULT_SHIFTS,
    dilation_px: int = DEFAULT_DILATION_PX,
    fill: Fill = DEFAULT_FILL,
    axis: Axis = DEFAULT_AXIS,
    class1_share: float = DEFAULT_CLASS1_SHARE,
    overwrite: bool = False,
) -> ReportFiles:
    """Run VisualBackProp and the shift test on one frame and write Figures 3, 4, 7, 8 and the CSV."""
    out_dir = Path(out_dir)
    fmts = parse_formats(formats)
    targets = [out_dir / f"{name}.{f}" for name in NAMES.values() for f in fmts]
    targets.append(out_dir / f"{NAMES['steering_vs_shift']}.csv")
    if not overwrite:  # check first, so a refusal leaves no half-written report behind
        for p in targets:
            if p.exists():
                raise PilotNetError(
                    f"{p}: already exists; pass overwrite (--overwrite) to replace it"
                )
    roi = resolve_roi(model, roi)
    result = shift_test(
        model,
        frame,
        roi,
        shifts,
        dilation_px=dilation_px,
        method=method,
        fill=fill,
        axis=axis,
        class1_share=class1_share,
    )
    vbp = visual_backprop(model, model_input(model, frame, roi).to(next(model.parameters()).device))
    figures = {
        "mask_creation": mask_creation_figure(
            vbp, 0, crop_resize(frame, roi, input_size(model)), level_names(model)
        ),
        "salient_objects": salient_objects_figure(frame, result.mask_frame, roi, method),
        "roi_panels": roi_panels_figure(frame, result),
        "steering_vs_shift": steering_vs_shift_figure(result),
    }
    return ReportFiles(_write_report_folder(out_dir, figures, fmts, result), result)


def _write_report_folder(
    out_dir: Path, figures: dict[str, Figure], fmts: list[str], result: ShiftTestResult
) -> list[Path]:
    """Write the figures and the CSV into a temporary folder beside `out_dir`, then rename it into
    place (or move its files into an existing `out_dir`): a killed export leaves no half-filled
    folder under the final name, and the next one removes the temporary."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_folder_beside(out_dir)
    try:
        written: list[Path] = []
        for key, fig in figures.items():
            written += save_figure(fig, tmp / NAMES[key], fmts, overwrite=True)
        written.append(
            write_shift_csv(result, tmp / f"{NAMES['steering_vs_shift']}.csv", overwrite=True)
        )
        if not out_dir.exists():
            os.rename(tmp, out_dir)
        else:
            for f in written:
                os.replace(f, out_dir / f.name)
            tmp.rmdir()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [out_dir / f.name for f in written]


# --- the trust checks (pilotnet.explain.deletion, .sanity) ------------------------------------


def deletion_figure(curves: DeletionCurves, method: str = "") -> Figure:
    """Deletion and insertion curves: the share of the steering left (or back) as pixels go
    (or return) in mask order, against random order."""
    fig = Figure(figsize=(8.6, 3.6), dpi=DPI, layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    scored = not curves.reason
    for ax, name, title in (
        (axes[0], "deletion", "Deletion (lower area is better)"),
        (axes[1], "insertion", "Insertion (higher area is better)"),
    ):
        ours, rand = getattr(curves, name), getattr(curves, f"{name}_random")
        if scored:
            ours, rand = curves.remaining(ours), curves.remaining(rand)
        x = curves.fractions * 100
        ax.plot(x, ours, "-", color="tab:green", lw=2, label=f"{method or 'mask'} order")
        if np.isfinite(rand).any():
            ax.plot(x, rand, "--", color="0.45", lw=1.5, label="random order")
        area = getattr(curves, f"{name}_area")
        rarea = getattr(curves, f"{name}_random_area")
        ax.set_title(f"{title}\narea {area:.2f}, random {rarea:.2f}", fontsize=10)
        ax.set_xlabel("pixels removed (%)" if name == "deletion" else "pixels put back (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0].set_ylabel(
        "share of the steering from the blurred image's" if scored else "steering output (1/m)"
    )
    if not scored:
        fig.suptitle(curves.reason, fontsize=9)
    return fig


def randomisation_figure(results: list[RandomisationResult], steps: int = 5) -> Figure:
    """The randomisation strip: each method's mask as the layers are randomised from the top."""
    if not results:
        raise ValueError("no randomisation results to draw")
    n = len(results[0].layers)
    picks = sorted({round(i * (n - 1) / max(steps - 1, 1)) for i in range(steps)}) if n else []
    fig = Figure(
        figsize=(1.9 * (len(picks) + 1), 1.05 * len(results) + 0.6), dpi=DPI, layout="constrained"
    )
    axes = np.atleast_2d(fig.subplots(len(results), len(picks) + 1, squeeze=False))
    for row, r in zip(axes, results, strict=True):
        row[0].imshow(r.original, cmap=MASK_CMAP, vmin=0, vmax=1)
        row[0].set_ylabel(r.method, fontsize=8)
        row[0].set_title("trained", fontsize=8)
        for ax, i in zip(row[1:], picks, strict=True):
            ax.imshow(r.masks[i], cmap=MASK_CMAP, vmin=0, vmax=1)
            ax.set_title(f"to {r.layers[i]}\nrank {r.rank_correlation[i]:.2f}", fontsize=7)
        for ax in row:
            _bare(ax)
    fig.suptitle(
        "Masks as the layers are randomised, output layer first (rank correlation with the trained mask)",
        fontsize=9,
    )
    return fig
