"""`pilotnet info PATH [--json]`: what a drive log holds, or what a model file is."""

from __future__ import annotations

import argparse
import json
import os
import stat
import warnings

from pilotnet.commands.export import add_limit_arguments, read_limits


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "info",
        help="describe a drive log (frames, topics, rate) or a model file (layers, input, output)",
        description=(
            "Open an MCAP drive log and print its frames, camera topic, steering topic, width, "
            "height, duration, frame rate, steering unit and what was assumed to get it; or open "
            "a model file of any supported kind (project checkpoint, Keras .h5, state_dict, "
            "TorchScript, torch.export) and print its format, layers, parameters, input and output."
        ),
    )
    p.add_argument("path", metavar="PATH", help="an MCAP file or a model file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--camera-topic", default=None, help="camera topic (default: found by schema)")
    p.add_argument(
        "--steering-topic", default=None, help="steering topic (default: found by schema)"
    )
    add_limit_arguments(p)
    p.set_defaults(func=run)


def _is_mcap(path: str) -> bool:
    """Whether PATH is read as a drive log: MCAP's magic, or anything that is not a plain file
    (the log reader refuses FIFOs, folders and devices in one line; opening a FIFO would hang)."""
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return True
        with open(path, "rb") as f:
            return f.read(5) == b"\x89MCAP"
    except OSError:
        return True  # let the log reader say what is wrong with the path


def _run_model(args: argparse.Namespace) -> int:
    from pilotnet.model.formats import model_info, open_model

    info = model_info(open_model(args.path))
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['path']}: {info['format']}, {info['parameters']:,} parameters")
    print(
        f"input  {info['input']['height']}x{info['input']['width']}, card {info['card']['input']}"
    )
    print(f"output {info['output']}")
    for layer in info["layers"]:
        shape = "x".join(str(v) for v in layer["output"])
        extra = ", ".join(
            f"{k} {layer[k]}" for k in ("kernel", "stride", "activation") if k in layer
        )
        print(f"  {layer['name']:<14} {layer['kind']:<11} -> {shape:<12} {extra}")
    for note in info["notes"]:
        print(f"note   {note}")
    return 0


def run(args: argparse.Namespace) -> int:
    from pilotnet.logs.reader import RecordingWarning, open_recording

    if not _is_mcap(args.path) and not args.path.endswith(".mcap"):
        return _run_model(args)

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
