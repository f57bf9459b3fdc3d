"""`pilotnet info PATH [--json]`: what a drive log holds and how its steering is read."""

from __future__ import annotations

import argparse
import json
import warnings

from pilotnet.commands.export import add_limit_arguments, read_limits


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "info",
        help="describe a drive log: frames, camera and steering topics, size, duration, rate",
        description=(
            "Open an MCAP drive log and print its frames, camera topic, steering topic, width, "
            "height, duration, frame rate, steering unit and what was assumed to get it."
        ),
    )
    p.add_argument("path", metavar="PATH", help="an MCAP file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--camera-topic", default=None, help="camera topic (default: found by schema)")
    p.add_argument(
        "--steering-topic", default=None, help="steering topic (default: found by schema)"
    )
    add_limit_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pilotnet.logs.reader import RecordingWarning, open_recording

    with warnings.catch_warnings():
        # Warnings (truncation, ...) are part of the report below, not noise on stderr.
        warnings.simplefilter("ignore", RecordingWarning)
        with open_recording(
            args.path, args.camera_topic, args.steering_topic, limits=read_limits(args)
        ) as rec:
            info = rec.info()
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    rows = [
        ("file", info["path"]),
        ("frames", info["frames"]),
        ("camera topic", info["camera_topic"]),
        ("steering topic", info["steering_topic"] or "none (the explorer shows predictions only)"),
        ("width", info["width"]),
        ("height", info["height"]),
        ("duration_s", f"{info['duration_s']:.3f}"),
        ("frame rate", f"{info['fps']:.3f} fps"),
        ("steering unit", info["steering_unit"] or "-"),
        ("steering source", info["steering_source"] or "-"),
        ("roi", ", ".join(f"{k} {v:g}" for k, v in info["roi"].items()) if info["roi"] else "-"),
        ("index", "message indexes" if info["indexed"] else "scanned (no index in the file)"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    for label, items in (
        ("assumed", info["assumptions"]),
        ("note", info["notes"]),
        ("warning", info["warnings"]),
    ):
        for item in items:
            if label == "note" and item in info["assumptions"]:
                continue
            print(f"{label:<{width}}  {item}")
    print("topics:")
    for t, d in info["topics"].items():
        print(f"  {t}  {d['schema'] or '(no schema)'}  {d['messages']} messages")
    return 0
