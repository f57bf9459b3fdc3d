"""`pilotnet train`: train PilotNet on drive logs, or rebuild the shipped model from nothing (--ship)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from pilotnet.commands.args import (
    check_output_folder,
    fraction,
    int_range,
    nonnegative_float,
    positive_float,
    seed,
    signed_float,
)
from pilotnet.errors import PilotNetError
from pilotnet.model.roi import Roi

# Bounds of the numbers `train` takes: each keeps one run's memory and time finite (the samples of
# every view are held in memory, a batch is one tensor) and the loss well defined.
MAX_STEPS = 10_000_000
MAX_BATCH = 4096
MAX_VIEWS = 16  # --augment: shifted views per frame
MAX_FPS = 100.0
AUTO_SEGMENTS = 5  # one recording: cut into at least this many stretches for the validation split
AUTO_SEGMENT_MAX_S = 30.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train PilotNet on recordings, or rebuild the shipped model (--ship)",
        description=(
            "Train PilotNet on drive logs: frames sampled at 10 fps, curves over-sampled, random "
            "shifts and rotations by the flat-ground viewpoint transform with the label corrected "
            "to return to the lane centre in 2 s, side cameras as fixed shifts, validation split by "
            "recording. A single recording (without --val) is split by time instead: into "
            f"stretches of --segment-s seconds (default: {AUTO_SEGMENT_MAX_S:g} s, shorter for "
            f"a log under {AUTO_SEGMENTS * AUTO_SEGMENT_MAX_S:g} s so that it makes "
            f"{AUTO_SEGMENTS}), whole stretches held out. Writes OUT/checkpoint.pt (resumable), "
            "OUT/model.pt, OUT/losses.csv and OUT/losses.png. With --ship: generate road-world "
            "drives and train the shipped model into OUT (OUT/pilotnet.pt); the package's own "
            "weights change only with --replace-shipped."
        ),
    )
    p.add_argument("recordings", nargs="*", type=Path, help="MCAP drive logs or folders of them")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/train)")
    p.add_argument("--ship", action="store_true", help="rebuild the shipped model from nothing")
    p.add_argument(
        "--replace-shipped",
        action="store_true",
        help="with --ship: also replace the package's pilotnet/weights/pilotnet.pt, keeping the "
        "old file beside it as pilotnet.pt.bak-<UTC time>",
    )
    p.add_argument(
        "--dagger-worlds",
        type=int_range(0, 300),
        default=None,
        help="with --ship: DAgger; after --dagger-after steps the model drives N more training "
        "worlds (seeds 200.., the unmarked scenarios in turn) in closed loop, and the frames it "
        "sees join the training set, labelled with the return to the lane centre from where it "
        "drove (default 24, the shipped recipe; 0: off)",
    )
    p.add_argument(
        "--dagger-after",
        type=int_range(1, MAX_STEPS),
        default=None,
        help="with --dagger-worlds: the training step at which the model drives (default 3000)",
    )
    p.add_argument(
        "--steps",
        type=int_range(1, MAX_STEPS),
        default=None,
        help="optimizer steps (default 3000)",
    )
    p.add_argument("--batch-size", type=int_range(1, MAX_BATCH), default=64)
    p.add_argument(
        "--lr",
        type=positive_float(1.0),
        default=1e-3,
        help="Adam learning rate (cosine-decayed)",
    )
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--mirror", action="store_true", help="also train on mirrored frames")
    p.add_argument(
        "--activation-l1",
        type=nonnegative_float(100.0),
        default=0.0,
        metavar="W",
        help="penalise the mean conv activation with weight W (the shipped model: 0.3); "
        "sparser feature maps make VisualBackProp's masks follow what steers. The right weight "
        "depends on the data: too strong silences layers (a warning says so)",
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="MODEL",
        help="start from this PilotNet checkpoint's weights instead of random ones (fine-tuning: "
        "'shipped' for the package's road-world model); the new model reads the ROI of the "
        "training data",
    )
    p.add_argument(
        "--shuffle-labels",
        action="store_true",
        help="train on the frames with their steering labels permuted (seeded by --seed): the "
        "model of the data-randomisation sanity check, which cannot learn to steer; never a "
        "model to drive with",
    )
    _add_data_options(p)
    p.set_defaults(func=run)


def _add_data_options(p: argparse.ArgumentParser) -> None:
    """The options that choose and augment the frames trained and validated on."""
    p.add_argument("--val", type=Path, nargs="*", default=None, help="validation recordings")
    p.add_argument(
        "--val-fraction",
        type=fraction,
        default=0.2,
        help="share of the recordings (or stretches) held out (default 0.2)",
    )
    p.add_argument(
        "--segment-s",
        type=positive_float(86_400.0, "s"),
        default=None,
        help="split each log into stretches of this many seconds for the validation split "
        f"(default with one recording: {AUTO_SEGMENT_MAX_S:g} s, or its length / "
        f"{AUTO_SEGMENTS} if shorter)",
    )
    p.add_argument(
        "--fps",
        type=positive_float(MAX_FPS),
        default=10.0,
        help="frames per second sampled from logs",
    )
    p.add_argument(
        "--augment",
        type=int_range(0, MAX_VIEWS),
        default=2,
        help="shifted/rotated views per frame",
    )
    p.add_argument(
        "--max-shift",
        type=nonnegative_float(5.0, "m"),
        default=1.0,
        help="largest lateral shift (m)",
    )
    p.add_argument(
        "--max-yaw-deg",
        type=nonnegative_float(45.0, "degrees"),
        default=6.0,
        help="largest rotation (degrees)",
    )
    p.add_argument(
        "--camera-height",
        type=positive_float(20.0, "m"),
        default=None,
        help="camera above road (m)",
    )
    p.add_argument(
        "--camera-pitch-deg",
        type=signed_float(80.0, "degrees"),
        default=None,
        help="camera pitch, down +",
    )
    p.add_argument(
        "--speed",
        type=positive_float(100.0, "m/s"),
        default=10.0,
        help="speed (m/s) where logs have none",
    )
    p.add_argument(
        "--side-camera",
        action="append",
        default=[],
        metavar="TOPIC=OFFSET",
        help="a side camera topic and its lateral offset in metres (right +, left -), repeatable",
    )
    p.add_argument(
        "--smooth-steering",
        type=nonnegative_float(10.0, "s"),
        default=0.0,
        metavar="S",
        help="smooth the logged steering in time by a Gaussian of S seconds before training and "
        "validating on it (keyboard logs steer in pulses of full lock and zeros); default 0: "
        "as recorded",
    )
    p.add_argument("--roi", default=None, help="ROI 'left,top,width,height' (default: the log's)")
    p.add_argument(
        "--no-resume", action="store_true", help="start over even if OUT has a checkpoint"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def find_recordings(paths: list[Path]) -> list[Path]:
    """Files as given, folders expanded to their *.mcap files (sorted)."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise PilotNetError(f"{p}: folder has no .mcap recordings")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise PilotNetError(f"{p}: no such recording")
    return out


def parse_side_cameras(items: list[str]) -> dict[str, float]:
    cams = {}
    for it in items:
        topic, _, off = it.rpartition("=")
        try:
            cams[topic] = float(off)
        except ValueError:
            topic = ""
        if not topic:
            raise PilotNetError(
                f"--side-camera {it!r}: expected TOPIC=OFFSET_M, e.g. /left/image=-0.8"
            )
    return cams


def run(args: argparse.Namespace) -> int:
    from pilotnet.training import train as training

    if args.ship:
        return _ship(args)
    if args.replace_shipped:
        raise PilotNetError("--replace-shipped goes with --ship")
    if args.dagger_worlds is not None or args.dagger_after is not None:
        raise PilotNetError("--dagger-worlds and --dagger-after go with --ship")
    if not args.recordings:
        raise PilotNetError("no recordings given (or pass --ship to rebuild the shipped model)")
    cfg = training.TrainConfig(
        steps=args.steps or 3000,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        mirror=args.mirror,
        activation_l1=args.activation_l1,
        shuffle_labels=args.shuffle_labels,
        init_from=_init_path(args.init),
    )
    if args.shuffle_labels:
        print("shuffled labels: this model learns no steering (data-randomisation check only)")
    out = args.out or Path("runs/train")
    check_output_folder(out)
    inputs = find_recordings(args.recordings) + (find_recordings(args.val) if args.val else [])
    for name in ("checkpoint.pt", "model.pt", "losses.csv", "losses.png"):
        if any(_same_file(out / name, p) for p in inputs):
            raise PilotNetError(f"{out / name}: is one of the recordings; choose another --out")
    train_set, val_set, roi, prov = load_training_data(args)
    if cfg.init_from:
        prov["initialised_from"] = {"file": cfg.init_from, "sha256": _sha256(cfg.init_from)}
    print(
        f"training on {len(train_set)} samples ({len(set(train_set.groups.tolist()))} groups), "
        f"validating on {len(val_set)} ({len(set(val_set.groups.tolist()))} groups); "
        f"ROI {roi.left:g},{roi.top:g},{roi.width:g},{roi.height:g} (left,top,width,height)"
    )
    t0 = time.monotonic()
    res = training.train(
        train_set,
        val_set,
        out,
        cfg,
        roi=roi,
        provenance=prov,
        resume=not args.no_resume,
        progress=not args.quiet,
    )
    f = res.final
    print(
        f"done: {res.steps_done} steps in {time.monotonic() - t0:.0f} s; validation MAE "
        f"{f.get('val_mae', math.nan):.5f} 1/m, RMSE {f.get('val_rmse', math.nan):.5f} 1/m; "
        f"model {out / 'model.pt'}"
    )
    if res.silent_layers:
        print(
            f"warning: {out / 'model.pt'}: conv layer(s) {res.silent_layers} never fire on the "
            "validation frames, so the model's output is constant; lower --activation-l1 "
            f"(was {cfg.activation_l1:g})",
            file=sys.stderr,
        )
    return 0


def _init_path(name: str | None) -> str:
    """The checkpoint --init names ('' for none), refused at once if it cannot be trained from."""
    from pilotnet.model.checkpoint import SHIPPED_MODEL, load_checkpoint

    if not name:
        return ""
    path = SHIPPED_MODEL if name == "shipped" else Path(name)
    load_checkpoint(path)  # a one-line CheckpointError for a missing, foreign or imported file
    return str(path.resolve())


def _sha256(path: str) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _same_file(a: Path, b: Path) -> bool:
    import os

    return a.exists() and b.exists() and os.path.samefile(a, b)


def _ship(args: argparse.Namespace) -> int:
    if args.recordings:
        raise PilotNetError("--ship builds its own drives; give no recordings")
    if getattr(args, "shuffle_labels", False):
        raise PilotNetError(
            "--shuffle-labels trains a sanity-check model on given recordings, not --ship"
        )
    if getattr(args, "init", None):
        raise PilotNetError(
            "--ship trains the shipped model from random weights; --init is not used"
        )
    from dataclasses import replace

    from pilotnet.training.shipped import ShipRecipe, rebuild_shipped

    out = args.out or Path("runs/ship")
    check_output_folder(out)
    recipe = ShipRecipe()
    if args.dagger_worlds is not None:
        recipe = replace(recipe, dagger_worlds=args.dagger_worlds)
    if args.dagger_after is not None:
        if not recipe.dagger_worlds:
            raise PilotNetError("--dagger-after goes with --dagger-worlds N")
        recipe = replace(recipe, dagger_after_steps=args.dagger_after)
    rebuild_shipped(
        out=out,
        steps=args.steps,
        seed=args.seed,
        progress=not args.quiet,
        recipe=recipe,
        replace_shipped=args.replace_shipped,
    )
    return 0


def auto_segment_s(timestamps_ns) -> float:
    """Stretch length for the time split of a single recording: AUTO_SEGMENT_MAX_S, or shorter so
    that the recording makes AUTO_SEGMENTS stretches."""
    span_s = (int(timestamps_ns[-1]) - int(timestamps_ns[0])) / 1e9 if len(timestamps_ns) else 0.0
    # a hair over span / N, so that the last frame does not open a stretch of its own
    return max(min(AUTO_SEGMENT_MAX_S, span_s / AUTO_SEGMENTS * (1 + 1e-6)), 1e-3)


def _roi_of(args: argparse.Namespace, rec, path: Path) -> Roi:
    """--roi (fractions, or pixels of this recording's frames), else the recording's own ROI."""
    if not args.roi:
        return rec.roi or Roi()
    try:
        return Roi.parse(args.roi, rec.width, rec.height)
    except ValueError as e:
        raise PilotNetError(f"{path}: --roi {args.roi}: {e}") from None


def _camera_of(args: argparse.Namespace, rec):
    import math as _math

    from pilotnet.training.samples import camera_of

    pitch = None if args.camera_pitch_deg is None else _math.radians(args.camera_pitch_deg)
    return camera_of(rec, args.camera_height, pitch)


def load_training_data(args: argparse.Namespace):
    """(train SampleSet, validation SampleSet, ROI, provenance) from the command's arguments."""
    import math as _math

    from pilotnet.logs.reader import open_recording
    from pilotnet.training.augment import AugmentRange
    from pilotnet.training.samples import concat, curve_weights, recording_samples

    paths = find_recordings(args.recordings)
    val_paths = find_recordings(args.val) if args.val else []
    side = parse_side_cameras(args.side_camera)
    aug = AugmentRange(args.max_shift, _math.radians(args.max_yaw_deg))
    # One log: hold out whole stretches of it rather than random frames (neighbours look alike).
    auto_segments = args.segment_s is None and len(paths) == 1 and not val_paths
    roi = None
    sets: dict[str, list] = {"train": [], "val": []}
    for kind, group in (("train", paths), ("val", val_paths)):
        for k, path in enumerate(group):
            with open_recording(path) as rec:
                roi = roi or _roi_of(args, rec, path)
                segment_s = args.segment_s
                if auto_segments:
                    segment_s = auto_segment_s(rec.timestamps_ns)
                    print(
                        f"one recording: validating on whole stretches of {segment_s:.3g} s held "
                        "out of it (--segment-s sets the length, --val a separate recording)"
                    )
                train = kind == "train"
                sets[kind].append(
                    recording_samples(
                        rec,
                        roi,
                        fps=args.fps,
                        augment_per_frame=args.augment if train else 0,
                        augment_range=aug,
                        camera=_camera_of(args, rec),
                        default_speed_mps=args.speed,
                        side_cameras=side if train else None,
                        seed=args.seed * 7919 + k,
                        group_name=str(path),
                        segment_s=segment_s,
                        smooth_s=args.smooth_steering,
                    )
                )
    every = concat(sets["train"])
    if len(every) == 0:
        raise PilotNetError(f"{paths[0]}: no frames with steering to train on")
    if val_paths:
        train_set, val_set = every, concat(sets["val"])
    else:
        train_set, val_set = _split(every, paths, args)
        # Held-out groups are validated on the frames as recorded, not on augmented views.
        val_set = val_set.recorded_only()
    import torch

    train_set.weights = torch.from_numpy(curve_weights(train_set.labels.numpy()))
    prov = {
        "data": [str(p) for p in paths],
        "validation": sorted(set(val_set.group_names[g] for g in set(val_set.groups.tolist())))
        if len(val_set)
        else [],
        "augmentation": {
            "views_per_frame": args.augment,
            "max_shift_m": args.max_shift,
            "max_yaw_deg": args.max_yaw_deg,
            "side_cameras": side,
            "label_correction": "kappa - 6 d / L^2 - 4 psi / L (d, psi left +), L = 2 s * speed",
        },
        "fps": args.fps,
        **({"steering_smoothed_s": args.smooth_steering} if args.smooth_steering else {}),
    }
    return train_set, val_set, roi, prov


def _split(every, paths: list[Path], args: argparse.Namespace):
    """(train, validation) by group; a one-line error where there are too few groups."""
    from pilotnet.training.samples import split_by_group

    n_groups = len(set(every.groups.tolist()))
    if n_groups < 2:
        what = (
            f"{paths[0]}: one recording whose frames with steering all fall in one stretch"
            if len(paths) == 1
            else f"{len(paths)} recordings with frames in only one of them"
        )
        raise PilotNetError(
            f"{what}: a validation split needs two; give another recording, --val FILE or a "
            "shorter --segment-s"
        )
    return split_by_group(every, args.val_fraction, args.seed)
