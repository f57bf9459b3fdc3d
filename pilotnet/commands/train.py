"""`pilotnet train`: train PilotNet on drive logs, or rebuild the shipped model from nothing (--ship)."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from pilotnet.errors import PilotNetError
from pilotnet.model.roi import Roi


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train PilotNet on recordings, or rebuild the shipped model (--ship)",
        description=(
            "Train PilotNet on drive logs: frames sampled at 10 fps, curves over-sampled, random "
            "shifts and rotations by the flat-ground viewpoint transform with the label corrected "
            "to return to the lane centre in 2 s, side cameras as fixed shifts, validation split by "
            "recording. Writes OUT/checkpoint.pt (resumable), OUT/model.pt, OUT/losses.csv and "
            "OUT/losses.png. With --ship: generate road-world drives and train the shipped model."
        ),
    )
    p.add_argument("recordings", nargs="*", type=Path, help="MCAP drive logs or folders of them")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/train)")
    p.add_argument("--ship", action="store_true", help="rebuild the shipped model from nothing")
    p.add_argument("--steps", type=int, default=None, help="optimizer steps (default 3000)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (cosine-decayed)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mirror", action="store_true", help="also train on mirrored frames")
    p.add_argument(
        "--activation-l1",
        type=float,
        default=0.0,
        metavar="W",
        help="penalise the mean conv activation with weight W (the shipped model: 0.2); "
        "sparser feature maps make VisualBackProp's masks follow what steers. The right weight "
        "depends on the data: too strong silences layers (a warning says so)",
    )
    p.add_argument("--val", type=Path, nargs="*", default=None, help="validation recordings")
    p.add_argument("--val-fraction", type=float, default=0.2, help="recordings held out")
    p.add_argument(
        "--segment-s",
        type=float,
        default=None,
        help="split each log into segments of this many seconds for the validation split "
        "(default: 30 s when only one recording is given)",
    )
    p.add_argument("--fps", type=float, default=10.0, help="frames per second sampled from logs")
    p.add_argument("--augment", type=int, default=2, help="shifted/rotated views per frame")
    p.add_argument("--max-shift", type=float, default=1.0, help="largest lateral shift (m)")
    p.add_argument("--max-yaw-deg", type=float, default=6.0, help="largest rotation (degrees)")
    p.add_argument("--camera-height", type=float, default=None, help="camera above road (m)")
    p.add_argument("--camera-pitch-deg", type=float, default=None, help="camera pitch, down +")
    p.add_argument("--speed", type=float, default=10.0, help="speed (m/s) where logs have none")
    p.add_argument(
        "--side-camera",
        action="append",
        default=[],
        metavar="TOPIC=OFFSET",
        help="a side camera topic and its lateral offset in metres (right +, left -), repeatable",
    )
    p.add_argument("--roi", default=None, help="ROI 'left,top,width,height' (default: the log's)")
    p.add_argument(
        "--no-resume", action="store_true", help="start over even if OUT has a checkpoint"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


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
        if args.recordings:
            raise PilotNetError("--ship builds its own drives; give no recordings")
        from pilotnet.training.shipped import rebuild_shipped

        rebuild_shipped(out=args.out, steps=args.steps, seed=args.seed, progress=not args.quiet)
        return 0
    if not args.recordings:
        raise PilotNetError("no recordings given (or pass --ship to rebuild the shipped model)")
    cfg = training.TrainConfig(
        steps=args.steps or 3000,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        mirror=args.mirror,
        activation_l1=args.activation_l1,
    )
    train_set, val_set, roi, prov = load_training_data(args)
    out = args.out or Path("runs/train")
    print(
        f"training on {len(train_set)} samples ({len(set(train_set.groups.tolist()))} groups), "
        f"validating on {len(val_set)} ({len(set(val_set.groups.tolist()))} groups); ROI {roi}"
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


def load_training_data(args: argparse.Namespace):
    """(train SampleSet, validation SampleSet, ROI, provenance) from the command's arguments."""
    import math as _math

    from pilotnet.logs.reader import open_recording
    from pilotnet.training.augment import AugmentRange
    from pilotnet.training.samples import (
        camera_of,
        concat,
        curve_weights,
        recording_samples,
        split_by_group,
    )

    paths = find_recordings(args.recordings)
    val_paths = find_recordings(args.val) if args.val else []
    side = parse_side_cameras(args.side_camera)
    aug = AugmentRange(args.max_shift, _math.radians(args.max_yaw_deg))
    segment_s = args.segment_s
    if segment_s is None and len(paths) == 1 and not val_paths:
        segment_s = 30.0  # one log: hold out whole 30 s stretches rather than random frames
    roi = None
    sets = {"train": [], "val": []}
    for kind, group in (("train", paths), ("val", val_paths)):
        for k, path in enumerate(group):
            with open_recording(path) as rec:
                if roi is None:
                    roi = (
                        Roi.parse(args.roi, rec.width, rec.height)
                        if args.roi
                        else (rec.roi or Roi())
                    )
                pitch = (
                    None if args.camera_pitch_deg is None else _math.radians(args.camera_pitch_deg)
                )
                cam = camera_of(rec, args.camera_height, pitch)
                sets[kind].append(
                    recording_samples(
                        rec,
                        roi,
                        fps=args.fps,
                        augment_per_frame=args.augment if kind == "train" else 0,
                        augment_range=aug,
                        camera=cam,
                        default_speed_mps=args.speed,
                        side_cameras=side if kind == "train" else None,
                        seed=args.seed * 7919 + k,
                        group_name=str(path),
                        segment_s=segment_s,
                    )
                )
    every = concat(sets["train"])
    if len(every) == 0:
        raise PilotNetError(f"{paths[0]}: no frames with steering to train on")
    if val_paths:
        train_set, val_set = every, concat(sets["val"])
    else:
        train_set, val_set = split_by_group(every, args.val_fraction, args.seed)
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
    }
    return train_set, val_set, roi, prov
