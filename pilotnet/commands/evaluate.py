"""`pilotnet evaluate`: open-loop error, closed-loop autonomy, shift test, saliency vs labels, trust."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from pilotnet.atomic import write_atomically
from pilotnet.commands.args import check_output_folder, int_range
from pilotnet.commands.args import seed as seed_arg
from pilotnet.commands.model_flags import add_model_flags, resolve
from pilotnet.errors import PilotNetError
from pilotnet.options import METHODS, Method, check_choice

MAX_TRUST_FRAMES = 10_000  # each costs a shift test, deletion curves and a randomisation per method
MAX_DELETION_STEPS = 1000  # images per deletion curve: one batch of the model each
MAX_SHUFFLED_STEPS = 100_000
MAX_RANDOM_ROADS = 10_000  # each drives a whole road


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="open-loop MAE/RMSE, closed-loop autonomy, shift test, saliency vs ground truth, trust",
        description=(
            "Evaluate a model. On recordings: open-loop MAE and RMSE of 1/r against the logged "
            "steering, the shift test on sampled frames and, where the log has ground-truth labels, "
            "the saliency mass share per class. With --closed-loop: drive unseen road worlds, count "
            "interventions (> 1 m off the lane centre) and report the paper's autonomy. With "
            "--trust-frames N: every trust measure of every method over N frames (response "
            "score, deletion/insertion, parameter and data randomisation, temporal stability) "
            "as median, 10th and 90th percentiles, and every per-frame value in --json. The "
            "shift test's sizes follow the ROI width unless --dilation/--max-shift say otherwise."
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
    p.add_argument(
        "--road-m",
        type=float,
        default=None,
        help="length of each closed-loop road (default 1000; with --random-roads 1100, which "
        "drives 1025 m of each between the start and end margins)",
    )
    p.add_argument(
        "--random-roads",
        type=int_range(1, MAX_RANDOM_ROADS),
        default=0,
        help="with --closed-loop: drive N roads of seeds drawn at random above 10,000 (a new "
        "draw each run, printed; scenarios in turn), each to its end, instead of the fixed seeds "
        "from --seed; reports each road's autonomy, the worst, and where every intervention was",
    )
    p.add_argument(
        "--draw-seed",
        type=seed_arg,
        default=None,
        help="with --random-roads: repeat the draw of this seed (printed by every draw)",
    )
    p.add_argument(
        "--roads",
        type=road_list,
        default=None,
        metavar="SCENARIO:SEED,...",
        help="with --closed-loop: drive these roads, each to its end, reported like a draw "
        "(e.g. the roads where an earlier model left the lane, from a draw's table: "
        "mixed-random:2009909187,grass-edge:41)",
    )
    p.add_argument(
        "--workers",
        type=int_range(1, 256),
        default=os.cpu_count() or 1,
        help="with --random-roads: worker processes driving roads (default: one per core)",
    )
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
    _add_trust_options(p)
    p.add_argument("--every", type=int, default=1, help="open loop on every n-th frame")
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument("--markdown", type=Path, default=None, help="write the results tables")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_model_flags(p)
    p.set_defaults(func=run)


def _add_trust_options(p: argparse.ArgumentParser) -> None:
    """The trust checks' options, and the shift test's sizes (frame pixels or % of the ROI)."""
    from pilotnet.commands.saliency import add_shift_size_options

    p.add_argument(
        "--trust-frames",
        type=int_range(0, MAX_TRUST_FRAMES),
        default=0,
        help="frames for the trust checks of every method (0: none): the shift test's response "
        "score and fit quality, deletion and insertion areas against random order, cascading "
        "parameter randomisation, data randomisation and temporal stability, as medians with "
        "their 10th and 90th percentiles",
    )
    p.add_argument(
        "--deletion-steps",
        type=int_range(2, MAX_DELETION_STEPS),
        default=40,
        help="steps of the deletion and insertion curves (default 40)",
    )
    p.add_argument(
        "--shuffled-steps",
        type=int_range(0, MAX_SHUFFLED_STEPS),
        default=300,
        help="training steps of the shuffled-label model for the data-randomisation check, "
        "trained on the given recordings and cached (default 300; 0: skip the check)",
    )
    p.add_argument(
        "--cache",
        type=Path,
        default=Path("runs/cache"),
        help="folder for the shuffled-label models, keyed by their logs and settings "
        "(default runs/cache)",
    )
    add_shift_size_options(p)


def trust_settings(args: argparse.Namespace):
    """The trust checks' settings from the options: sizes per ROI width, checked on use."""
    from pilotnet.commands.args import check_roi_size
    from pilotnet.commands.saliency import MAX_DILATION_PX, shift_sizes
    from pilotnet.training.evaluate import TrustSettings

    st = TrustSettings(steps=args.deletion_steps)
    if args.dilation is not None:
        st.dilation = lambda w: check_roi_size(args.dilation, w, MAX_DILATION_PX, "--dilation")
    if args.max_shift is not None or args.step is not None:
        st.shifts = lambda w: shift_sizes(args.max_shift, args.step, None, w)[0]
    return st


def _trust(args: argparse.Namespace, model, recs, paths, methods) -> dict:
    """The trust checks on --trust-frames frames of the recordings, with the shuffled model."""
    from pilotnet.training import evaluate as ev

    shuffled, note = None, {}
    if args.shuffled_steps:
        check_output_folder(args.cache, "--cache")
        shuffled, path, cached = ev.shuffled_label_model(
            paths,
            args.cache,
            getattr(model, "roi", None),
            ev.ShuffledSettings(steps=args.shuffled_steps),
            progress=not args.quiet,
        )
        note = {"path": str(path), "cached": cached, "steps": args.shuffled_steps}
        print(f"shuffled-label model: {path} ({'cached' if cached else 'trained now'})")
    samples = ev.trust_samples(recs, args.trust_frames, model)
    trust = ev.trust_checks(model, samples, methods, trust_settings(args), shuffled)
    trust["shuffled_model"] = note
    return trust


def _closed_loop(args: argparse.Namespace, model) -> dict:
    """The closed-loop drive: the fixed seeds from --seed, or a random draw of --random-roads."""
    from pilotnet.training import simdrives

    if args.road_m is not None and not args.road_m > 2 * simdrives.END_MARGIN_M:
        raise PilotNetError(f"--road-m: {args.road_m:g} m is too short to drive a road")
    if args.roads:
        return simdrives.named_roads(
            model,
            args.roads,
            road_m=args.road_m or simdrives.RANDOM_ROAD_M,
            fps=args.fps,
            workers=args.workers,
            progress=not args.quiet,
        ).to_dict()
    if args.random_roads:
        return simdrives.random_roads(
            model,
            roads=args.random_roads,
            draw_seed=args.draw_seed,
            road_m=args.road_m or simdrives.RANDOM_ROAD_M,
            fps=args.fps,
            workers=args.workers,
            progress=not args.quiet,
            announce=lambda text: print(text, flush=True),
        ).to_dict()
    return simdrives.closed_loop(
        model,
        km=args.km,
        seed=args.seed,
        road_m=args.road_m or 1000.0,
        fps=args.fps,
        progress=not args.quiet,
    ).to_dict()


def road_list(text: str) -> list[tuple[str, int]]:
    """--roads: comma-separated SCENARIO:SEED pairs; argparse's one-line error for a bad one."""
    from pilotnet.sim.scenarios import SCENARIOS

    roads = []
    for item in (t.strip() for t in text.split(",")):
        name, _, num = item.rpartition(":")
        if name not in SCENARIOS or not num.isdigit():
            raise argparse.ArgumentTypeError(
                f"{item!r}: expected SCENARIO:SEED with a scenario of {', '.join(SCENARIOS)} and "
                "a seed of digits"
            )
        roads.append((name, int(num)))
    if len(roads) > MAX_RANDOM_ROADS:
        raise argparse.ArgumentTypeError(f"{len(roads)} roads: at most {MAX_RANDOM_ROADS}")
    return roads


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
    if (args.random_roads or args.draw_seed is not None) and not args.closed_loop:
        raise PilotNetError("--random-roads and --draw-seed go with --closed-loop")
    if args.draw_seed is not None and not args.random_roads:
        raise PilotNetError("--draw-seed goes with --random-roads N")
    if args.roads and (args.random_roads or not args.closed_loop):
        raise PilotNetError("--roads goes with --closed-loop, instead of --random-roads")
    model, _label = resolve(args)
    results: dict = {
        "model": str(args.model or "shipped"),
        "provenance": getattr(model, "provenance", {}),
    }

    if args.recordings:
        from pilotnet.logs.reader import open_recording

        paths = find_recordings(args.recordings)
        recs = [open_recording(p) for p in paths]
        try:
            results["open_loop"] = ev.open_loop(model, recs, every=args.every).to_dict()
            if args.shift_frames or args.saliency_frames:
                frames, labels = ev.spread_frames(
                    recs, max(args.shift_frames, args.saliency_frames)
                )
                if args.shift_frames:
                    sizes = trust_settings(args)
                    results["shift"] = [
                        ev.shift_summary(
                            model, frames[: args.shift_frames], method=m, sizes=sizes
                        ).to_dict()
                        for m in methods
                    ]
                have = [(f, lab) for f, lab in zip(frames, labels, strict=True) if lab is not None]
                if args.saliency_frames and have:
                    from pilotnet.sim.labels import CLASS_NAMES

                    fs, ls = zip(*have[: args.saliency_frames], strict=True)
                    scores = ev.saliency_vs_labels(model, fs, ls, CLASS_NAMES, methods=methods)
                    results["saliency"] = {m: s.to_dict() for m, s in scores.items()}
            if args.trust_frames:
                results["trust"] = _trust(args, model, recs, paths, methods)
        finally:
            for r in recs:
                r.close()
    if args.closed_loop:
        results["closed_loop"] = _closed_loop(args, model)

    md = ev.results_markdown(results)
    if "trust" in results:
        md += "\n" + ev.trust_markdown(results["trust"])
    print(md)
    if args.json:
        write_text(args.json, ev.to_json(results) + "\n", args.overwrite)
    if args.markdown:
        write_text(args.markdown, md, args.overwrite)
    sys.stdout.flush()
    return 0
