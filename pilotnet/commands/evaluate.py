"""`pilotnet evaluate`: open-loop error on logs, closed-loop autonomy, shift test, saliency vs labels."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pilotnet.atomic import write_atomically
from pilotnet.commands.model_flags import add_model_flags, resolve
from pilotnet.errors import PilotNetError
from pilotnet.options import METHODS, Method, check_choice


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="open-loop MAE/RMSE, closed-loop autonomy, shift test and saliency vs ground truth",
        description=(
            "Evaluate a model. On recordings: open-loop MAE and RMSE of 1/r against the logged "
            "steering, the shift test on sampled frames and, where the log has ground-truth labels, "
            "the saliency mass share per class. With --closed-loop: drive unseen road worlds, count "
            "interventions (> 1 m off the lane centre) and report the paper's autonomy."
        ),
    )
    p.add_argument("recordings", nargs="*", type=Path, help="MCAP drive logs or folders of them")
    p.add_argument(
        "--model",
        default=None,
        help="a checkpoint, Keras .h5, state_dict, TorchScript or torch.export file "
        "(default: the shipped model)",
    )
    p.add_argument("--closed-loop", action="store_true", help="drive unseen road worlds")
    p.add_argument("--km", type=float, default=10.0, help="closed-loop distance")
    p.add_argument("--seed", type=int, default=1000, help="first road-world seed (unseen: >= 1000)")
    p.add_argument("--road-m", type=float, default=1000.0, help="length of each closed-loop road")
    p.add_argument("--fps", type=float, default=10.0, help="closed-loop control rate")
    p.add_argument(
        "--shift-frames", type=int, default=0, help="frames for the shift test (0: none)"
    )
    p.add_argument("--saliency-frames", type=int, default=0, help="labelled frames for saliency")
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help=f"saliency methods, comma-separated, of {', '.join(METHODS)} (default: all)",
    )
    p.add_argument("--every", type=int, default=1, help="open loop on every n-th frame")
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--markdown", type=Path, default=None, help="write the results tables")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_model_flags(p)
    p.set_defaults(func=run)


def write_text(path: Path, text: str, overwrite: bool) -> None:
    """Atomic write; an existing file is kept unless `overwrite`."""
    if path.exists() and not overwrite:
        raise PilotNetError(f"{path}: already exists (pass --overwrite to replace it)")
    if not path.parent.is_dir():
        raise PilotNetError(f"{path}: folder {path.parent} does not exist")
    write_atomically(path, lambda tmp: tmp.write_text(text))


def parse_methods(text: str) -> list[Method]:
    """The comma-separated --methods value as method names; a one-line error naming a bad one."""
    return [check_choice(m, METHODS, "--methods: each method") for m in text.split(",") if m]


def run(args: argparse.Namespace) -> int:
    from pilotnet.commands.train import find_recordings
    from pilotnet.training import evaluate as ev

    if not args.recordings and not args.closed_loop:
        raise PilotNetError("nothing to evaluate: give recordings and/or --closed-loop")
    for out in (args.json, args.markdown):
        if out is not None and out.exists() and not args.overwrite:
            raise PilotNetError(f"{out}: already exists (pass --overwrite to replace it)")
    methods = parse_methods(args.methods)
    model, _label = resolve(args)
    results: dict = {
        "model": str(args.model or "shipped"),
        "provenance": getattr(model, "provenance", {}),
    }

    if args.recordings:
        from pilotnet.logs.reader import open_recording

        recs = [open_recording(p) for p in find_recordings(args.recordings)]
        try:
            results["open_loop"] = ev.open_loop(model, recs, every=args.every).to_dict()
            if args.shift_frames or args.saliency_frames:
                frames, labels = ev.spread_frames(
                    recs, max(args.shift_frames, args.saliency_frames)
                )
                if args.shift_frames:
                    results["shift"] = [
                        ev.shift_summary(model, frames[: args.shift_frames], method=m).to_dict()
                        for m in methods
                    ]
                have = [(f, lab) for f, lab in zip(frames, labels, strict=True) if lab is not None]
                if args.saliency_frames and have:
                    from pilotnet.sim.labels import CLASS_NAMES

                    fs, ls = zip(*have[: args.saliency_frames], strict=True)
                    scores = ev.saliency_vs_labels(model, fs, ls, CLASS_NAMES, methods=methods)
                    results["saliency"] = {m: s.to_dict() for m, s in scores.items()}
        finally:
            for r in recs:
                r.close()
    if args.closed_loop:
        from pilotnet.training.simdrives import closed_loop

        results["closed_loop"] = closed_loop(
            model,
            km=args.km,
            seed=args.seed,
            road_m=args.road_m,
            fps=args.fps,
            progress=not args.quiet,
        ).to_dict()

    md = ev.results_markdown(results)
    print(md)
    if args.json:
        write_text(args.json, ev.to_json(results) + "\n", args.overwrite)
    if args.markdown:
        write_text(args.markdown, md, args.overwrite)
    sys.stdout.flush()
    return 0
