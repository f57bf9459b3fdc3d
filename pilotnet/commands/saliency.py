"""`pilotnet saliency IMAGE`: saliency, the shift test and the report figures for one camera image."""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from pilotnet.commands.args import (
    check_output_folder,
    figure_formats,
    fraction,
    int_range,
)
from pilotnet.commands.model_flags import add_model_flags, resolve
from pilotnet.errors import PilotNetError
from pilotnet.options import (
    AXES,
    DEFAULT_AXIS,
    DEFAULT_CLASS1_SHARE,
    DEFAULT_DILATION_PX,
    DEFAULT_FILL,
    DEFAULT_METHOD,
    FILLS,
    METHODS,
    UNTRAINED,
    UNTRAINED_SEED,
)

# Bounds of the shift test's arguments: every shift is 3 images through the model in one batch,
# and the dilation's kernel grows with its square.
MAX_SHIFT_PX = 400
MAX_DILATION_PX = 200


def roi_argument(roi, width: int, height: int) -> str:
    """The ROI in frame pixels as `--roi` takes it: 'left,top,width,height px'."""
    x0, y0, x1, y1 = roi.pixels(width, height)
    return f"{x0},{y0},{x1 - x0},{y1 - y0} px (left,top,width,height, as --roi takes it)"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "saliency",
        help="saliency mask, shift test and report figures for one image",
        description=(
            "Compute the saliency mask of one camera image, run the paper's shift test (Class 1 "
            "= salient pixels dilated, Class 2 = the rest) and write Figures 3, 4, 7 and 8 of "
            "'Explaining How a Deep Neural Network Trained with End-to-End Learning Steers a Car' "
            "plus the Figure 8 data as CSV."
        ),
    )
    p.add_argument("image", type=Path, help="a camera image (JPEG, PNG, ...)")
    p.add_argument(
        "--model",
        default=None,
        help="checkpoint file (default: the shipped model); 'untrained' = a randomly "
        f"initialised PilotNet (seed {UNTRAINED_SEED}) with the default ROI, for demos and tests",
    )
    p.add_argument(
        "--roi",
        default=None,
        help="region of interest 'left,top,width,height' as fractions of the frame (all <= 1) "
        "or in pixels (default: the checkpoint's ROI)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default: saliency-IMAGESTEM)"
    )
    p.add_argument("--method", choices=METHODS, default=DEFAULT_METHOD, help="saliency method")
    p.add_argument(
        "--format",
        "--formats",
        type=figure_formats,
        default="png,svg,pdf",
        help="figure formats, comma-separated: some of png, svg, pdf (default: all three)",
    )
    p.add_argument(
        "--fill", choices=FILLS, default=DEFAULT_FILL, help="what fills uncovered pixels"
    )
    p.add_argument("--axis", choices=AXES, default=DEFAULT_AXIS, help="shift direction")
    p.add_argument(
        "--max-shift",
        type=int_range(0, MAX_SHIFT_PX),
        default=40,
        help=f"largest shift in frame pixels, at most {MAX_SHIFT_PX} (default 40)",
    )
    p.add_argument(
        "--step",
        type=int_range(1, MAX_SHIFT_PX),
        default=4,
        help="shift step in frame pixels (default 4)",
    )
    p.add_argument(
        "--dilation",
        type=int_range(0, MAX_DILATION_PX),
        default=DEFAULT_DILATION_PX,
        help=f"Class 1 dilation in frame pixels, at most {MAX_DILATION_PX}",
    )
    p.add_argument(
        "--class1-share",
        type=fraction,
        default=DEFAULT_CLASS1_SHARE,
        help="share of the ROI that Class 1 covers after dilation; sets the mask threshold "
        f"(default {DEFAULT_CLASS1_SHARE})",
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="also run the shift test with every saliency method and print their fidelity scores",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing figure files")
    add_model_flags(p)
    p.set_defaults(func=run)


def read_image(path: Path) -> np.ndarray:
    """A uint8 (H, W, 3) RGB image from any format OpenCV reads; PilotNetError naming the file."""
    if not path.is_file():
        raise PilotNetError(f"{path}: no such image file")
    data = np.fromfile(path, np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise PilotNetError(f"{path}: not an image OpenCV can read")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # OpenCV decodes to BGR; the project works in RGB


def run(args: argparse.Namespace) -> int:
    frame = read_image(args.image)
    h, w = frame.shape[:2]
    from pilotnet.model.roi import Roi

    model, _label = resolve(args)
    roi = None
    if args.roi is not None:
        try:
            roi = Roi.parse(args.roi, w, h)
        except ValueError as e:
            raise PilotNetError(f"{args.image}: --roi {args.roi}: {e}") from None
    from pilotnet.explain.figures import report_figures  # matplotlib only when needed

    # argparse leaves a default string as it is; a given --format is already a checked list
    formats = figure_formats(args.format) if isinstance(args.format, str) else args.format
    out = args.out if args.out is not None else Path(f"saliency-{args.image.stem}")
    check_output_folder(out)
    shifts = range(-args.max_shift, args.max_shift + 1, args.step)
    report = report_figures(
        model,
        frame,
        out,
        roi=roi,
        method=args.method,
        formats=formats,
        shifts=shifts,
        dilation_px=args.dilation,
        fill=args.fill,
        axis=args.axis,
        class1_share=args.class1_share,
        overwrite=args.overwrite,
    )
    r, f = report.result, report.result.fidelity
    name = (
        "untrained PilotNet (seeded)"
        if args.model == UNTRAINED
        else (args.model or "shipped model")
    )
    print(f"{args.image} ({w}x{h}), model: {name}, ROI {roi_argument(r.roi, w, h)}")
    print(f"steering output: {r.output:+.6g} 1/m")
    print(
        f"shift test ({r.method}, {len(r.shifts)} shifts along {r.axis}, fill {r.fill}): "
        f"Class 1 slope {f.class1_rel:.3f}x, Class 2 slope {f.class2_rel:.3f}x the whole image's"
    )
    if args.compare:
        from pilotnet.explain.shift import ShiftTestResult, compare_methods, fidelity_table

        others = [m for m in METHODS if m != r.method]
        results: dict[str, ShiftTestResult] = {r.method: r}
        results.update(
            compare_methods(  # type: ignore[arg-type]  # Literal keys are str keys
                model,
                frame,
                r.roi,
                others,
                shifts=shifts,
                dilation_px=args.dilation,
                fill=args.fill,
                axis=args.axis,
                class1_share=args.class1_share,
            )
        )
        print(
            "fidelity by method (slope relative to the whole image's; paper: Class 1 ~1, Class 2 ~0):"
        )
        print(fidelity_table(results))
    print(f"wrote {len(report.paths)} files to {out}/")
    return 0
