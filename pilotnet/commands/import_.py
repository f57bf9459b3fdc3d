"""`pilotnet import udacity|video|images ...`: turn other driving data into MCAP recordings."""

from __future__ import annotations

import argparse
from pathlib import Path

from pilotnet.commands import import_model
from pilotnet.commands.args import check_output_file, int_range, positive_float
from pilotnet.errors import RecordingError

MAX_ROWS = 100_000_000  # --limit
MAX_FPS = 1000.0
MAX_WIDTH = 16384


def _default_out(src: str) -> Path:
    p = Path(src.rstrip("/\\"))
    return Path(p.stem if p.is_file() else p.name).with_suffix(".mcap")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "import",
        help="convert a Udacity-simulator folder, a video or images to MCAP, or a model file to a checkpoint",
        description="Write a Foxglove-ready MCAP recording from driving data in another form. "
        "Source image bytes are kept as they are where possible; nothing is overwritten "
        "unless --overwrite is given.",
    )
    kinds = p.add_subparsers(dest="kind", metavar="KIND", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("-o", "--out", default=None, help="output .mcap (default: NAME.mcap here)")
        q.add_argument("--overwrite", action="store_true", help="replace an existing output file")

    u = kinds.add_parser("udacity", help="simulator folder: driving_log.csv + IMG/")
    u.add_argument("folder")
    u.add_argument(
        "--no-side-cameras", action="store_true", help="leave out the left and right cameras"
    )
    u.add_argument(
        "--limit", type=int_range(1, MAX_ROWS), default=None, help="import the first N rows only"
    )
    common(u)

    def steering_csv(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--csv", default=None, help="CSV with time_s/timestamp_ns and/or frame, and steering"
        )
        q.add_argument(
            "--steering-unit",
            default=None,
            choices=[
                "1/m",
                "road_wheel_rad",
                "road_wheel_deg",
                "steering_wheel_rad",
                "steering_wheel_deg",
            ],
            help="unit of a CSV column named 'steering' (default 1/m)",
        )

    _add_video(kinds, common, steering_csv)
    i = kinds.add_parser("images", help="a folder of images in name order")
    i.add_argument("folder")
    i.add_argument(
        "--fps",
        type=positive_float(MAX_FPS),
        default=10.0,
        help="frames per second (default 10)",
    )
    steering_csv(i)
    common(i)
    p.set_defaults(func=run)
    import_model.register_kind(kinds)  # sets its own func


def _inputs(args: argparse.Namespace) -> list[Path]:
    """The files an import reads: an output must never replace one of them."""
    from pilotnet.logs.importers import image_files

    named = [getattr(args, k, None) for k in ("video", "csv", "license")]
    files = [Path(p) for p in named if p]
    folder = Path(args.folder) if getattr(args, "folder", None) else None
    if folder is not None and folder.is_dir():
        if args.kind == "udacity":
            files.append(folder / "driving_log.csv")
            if (folder / "IMG").is_dir():
                files += image_files(folder / "IMG")
        else:
            files += image_files(folder)
    return files


def _add_video(kinds: argparse._SubParsersAction, common, steering_csv) -> None:
    """`pilotnet import video` and its options."""
    v = kinds.add_parser("video", help="a video file (mp4, ...) with an optional steering CSV")
    v.add_argument("video")
    steering_csv(v)
    v.add_argument(
        "--fps",
        type=positive_float(MAX_FPS),
        default=None,
        help="frame rate (default: the video's)",
    )
    v.add_argument(
        "--max-width",
        type=int_range(16, MAX_WIDTH),
        default=None,
        help="downscale wider frames to this width",
    )
    v.add_argument(
        "--quality",
        type=int_range(1, 100),
        default=90,
        help="JPEG quality of the frames (default 90)",
    )
    v.add_argument(
        "--roi", default=None, help="region of interest to store, 'left,top,width,height' fractions"
    )
    v.add_argument("--source", default=None, help="source credit stored in the metadata")
    v.add_argument(
        "--license", default=None, metavar="FILE", help="license text to store in the metadata"
    )
    common(v)


def run(args: argparse.Namespace) -> int:
    from pilotnet.logs import importers
    from pilotnet.model.roi import Roi

    src = getattr(args, "folder", None) or args.video
    out = Path(args.out) if args.out else _default_out(src)
    check_output_file(out, args.overwrite, _inputs(args))
    if args.kind == "udacity":
        report = importers.import_udacity(
            args.folder,
            out,
            overwrite=args.overwrite,
            side_cameras=not args.no_side_cameras,
            limit=args.limit,
        )
    elif args.kind == "video":
        meta = {}
        if args.license:
            try:
                meta["license"] = Path(args.license).read_text()
            except OSError as e:
                raise RecordingError(f"{args.license}: cannot read ({e.strerror})") from None
        try:
            roi = Roi.parse(args.roi) if args.roi else None
        except ValueError as e:
            raise RecordingError(f"--roi: {e}") from None
        report = importers.import_video(
            args.video,
            out,
            csv_path=args.csv,
            steering_unit=args.steering_unit,
            overwrite=args.overwrite,
            fps=args.fps,
            max_width=args.max_width,
            jpeg_quality=args.quality,
            source=args.source,
            metadata=meta,
            roi=roi,
        )
    else:
        report = importers.import_images(
            args.folder,
            out,
            fps=args.fps,
            csv_path=args.csv,
            steering_unit=args.steering_unit,
            overwrite=args.overwrite,
        )
    for line in importers.describe(report):
        print(line)
    return 0
