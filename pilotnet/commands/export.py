"""`pilotnet export`: the explorer's exports from the command line, for batch work.

pilotnet export monitor  LOG --frame N        the monitor view of one frame as PNG
pilotnet export figures  LOG --frame N        the paper's Figures 3, 4, 7, 8 (+ CSV)
pilotnet export video    LOG [--start --end]  an MP4 of the monitor over a frame range
pilotnet export analysed LOG [--start --end]  a copy of the log with predicted steering and
                                              saliency masks as extra topics (Foxglove)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pilotnet.atomic import check_not_input
from pilotnet.commands.model_flags import add_model_flags, resolve
from pilotnet.errors import PilotNetError
from pilotnet.options import DEFAULT_METHOD, METHODS, UNTRAINED

KINDS = ("monitor", "figures", "video", "analysed")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="write the explorer's views to files: monitor PNG, paper figures, MP4, analysed MCAP",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("kind", choices=KINDS, help="what to export")
    p.add_argument("recording", metavar="LOG", help="an MCAP drive log")
    p.add_argument(
        "--model",
        default=None,
        metavar="FILE",
        help=f"checkpoint (default: the shipped model; '{UNTRAINED}': seeded random weights)",
    )
    p.add_argument(
        "--method", default=DEFAULT_METHOD, help=f"saliency method, one of {', '.join(METHODS)}"
    )
    p.add_argument("--frame", type=int, default=0, help="frame for monitor and figures (default 0)")
    p.add_argument(
        "--start", type=int, default=0, help="first frame for video and analysed (default 0)"
    )
    p.add_argument(
        "--end", type=int, default=None, help="last frame, inclusive (default: the last)"
    )
    p.add_argument("--fps", type=float, default=None, help="video frame rate (default: the log's)")
    p.add_argument("--formats", default="png", help="figure formats, comma separated: png,svg,pdf")
    p.add_argument(
        "--out",
        default=None,
        metavar="PATH",
        help="output file (folder for figures); default: a name saying log, frame(s) and method, in the current folder",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    add_limit_arguments(p)
    add_model_flags(p)
    p.set_defaults(func=run_reporting_warnings)


def add_limit_arguments(p: argparse.ArgumentParser) -> None:
    """--max-chunk-mb and --max-image-mp: raise the reader's memory caps for unusual logs."""
    p.add_argument(
        "--max-chunk-mb",
        type=float,
        default=None,
        metavar="MB",
        help="largest decompressed chunk to read, MiB (default 256)",
    )
    p.add_argument(
        "--max-image-mp",
        type=float,
        default=None,
        metavar="MP",
        help="largest image to decode, mebipixels (default 64)",
    )


def read_limits(args: argparse.Namespace):
    """The ReadLimits the command line asks for; PilotNetError for a value that is not positive."""
    from pilotnet.logs.limits import ReadLimits

    try:
        return ReadLimits.from_megabytes(args.max_chunk_mb, args.max_image_mp)
    except ValueError as e:
        raise PilotNetError(f"--max-chunk-mb and --max-image-mp must be positive ({e})") from None


def _progress(desc: str):
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=desc, unit="frame")
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()

    return update


def run(args: argparse.Namespace) -> int:
    from app import export
    from app.analysis import Analyzer
    from pilotnet.logs.reader import open_recording

    if args.method not in METHODS:
        raise PilotNetError(f"--method must be one of {', '.join(METHODS)}, not {args.method!r}")
    limits = read_limits(args)
    model, _label = resolve(args)
    log = Path(args.recording)
    out = Path(args.out) if args.out else None
    if out is not None:
        check_not_input(out, [log])
    if args.kind in ("monitor", "figures"):
        with open_recording(log, limits=limits) as rec:
            export.frame_range(len(rec), args.frame, args.frame)
            roi = export.recording_roi(rec, log, model)
            if args.kind == "monitor":
                target = out or Path(
                    export.figure_name(log.name, args.frame, args.method, "monitor", "png")
                )
                export._check_target(target.resolve(), args.overwrite)
                img = export.monitor_frame(
                    rec, args.frame, Analyzer(model), roi, args.method, log.name
                )
                export.write_atomic(target, export.png_bytes(img), args.overwrite)
                print(target)
                return 0
            from pilotnet.explain.figures import report_figures

            frame = rec[args.frame].image
        folder = out or Path(
            f"{export.stem_of(log.name)}_frame{args.frame:05d}_{args.method}_figures"
        )
        files = report_figures(
            model, frame, folder, roi, args.method, args.formats, overwrite=args.overwrite
        )
        for p in files.paths:
            print(p)
        return 0
    with open_recording(log, limits=limits) as rec:
        frames = export.frame_range(len(rec), args.start, args.end)
    if args.kind == "video":
        target = out or Path(export.video_name(log.name, frames[0], frames[-1], args.method))
        path = export.export_video(
            log,
            target,
            model,
            frames[0],
            frames[-1],
            args.method,
            args.fps,
            args.overwrite,
            _progress("video"),
            limits=limits,
        )
    else:
        target = out or Path(export.analysed_name(log.name, frames[0], frames[-1], args.method))
        path = export.export_analysed(
            log,
            target,
            model,
            frames[0],
            frames[-1],
            args.method,
            args.overwrite,
            _progress("analysed"),
            limits=limits,
        )
    print(path)
    return 0


def run_reporting_warnings(args: argparse.Namespace) -> int:
    """`run`, with each RecordingWarning printed as one line on stderr."""
    import warnings

    from pilotnet.logs.reader import RecordingWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingWarning)
        try:
            return run(args)
        finally:
            # One line each, as the CLI prints errors, not Python's two-line warning format.
            for w in caught:
                if issubclass(w.category, RecordingWarning):
                    print(f"warning: {w.message}", file=sys.stderr)
