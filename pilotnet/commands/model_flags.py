"""The flags that say what a model file cannot: shared by `import model`, serve, saliency, evaluate."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from pilotnet.commands.args import positive_float
from pilotnet.options import COLOURS, OUTPUT_UNITS

if TYPE_CHECKING:
    import torch

    from pilotnet.model.formats import ImportOptions


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not HxW, e.g. 66x200") from None
    if not (1 <= h <= 4096 and 1 <= w <= 4096):
        raise argparse.ArgumentTypeError(f"{text!r} is not between 1x1 and 4096x4096")
    return h, w


def _strides(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not comma-separated integers") from None
    if not values or not all(1 <= v <= 16 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: strides are 1..16, one per conv layer")
    return values


def _crop(text: str):
    from pilotnet.model.roi import Roi

    try:
        return Roi.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_model_flags(p: argparse.ArgumentParser) -> None:
    """The model-card and architecture flags, in their own group of the help."""
    g = p.add_argument_group(
        "a model file of another framework (Keras .h5, state_dict, TorchScript, torch.export)"
    )
    g.add_argument(
        "--card", type=Path, default=None, help="a model.toml card (default: one beside the file)"
    )
    g.add_argument(
        "--normalize",
        default=None,
        help="what a Lambda layer or the data pipeline did, e.g. 'x/127.5-1'",
    )
    g.add_argument("--activation", default=None, help="relu, leaky_relu[:slope], elu or tanh")
    g.add_argument(
        "--input-size", type=_size, default=None, metavar="HxW", help="the input it was trained on"
    )
    g.add_argument(
        "--strides", type=_strides, default=None, help="one stride per conv layer, e.g. 2,2,2,1,1"
    )
    g.add_argument(
        "--crop",
        type=_crop,
        default=None,
        metavar="L,T,W,H",
        help="crop box as fractions of the camera frame",
    )
    g.add_argument("--colour", choices=COLOURS, default=None, help="channel order the model takes")
    g.add_argument(
        "--output-unit", choices=OUTPUT_UNITS, default=None, help="what the output means"
    )
    g.add_argument(
        "--full-scale-deg",
        type=positive_float(90.0, "deg"),
        default=None,
        help="for 'normalized': the road-wheel angle of 1.0",
    )


def import_options(args: argparse.Namespace) -> ImportOptions:
    """The ImportOptions the flags of `add_model_flags` give (the --card file read here)."""
    from pilotnet.model.card import read_card
    from pilotnet.model.formats import ImportOptions

    return ImportOptions(
        normalize=args.normalize,
        activation=args.activation,
        input_size=args.input_size,
        strides=args.strides,
        card=read_card(args.card) if args.card else None,
        crop=args.crop,
        colour=args.colour,
        output_unit=args.output_unit,
        full_scale_deg=args.full_scale_deg,
    )


def resolve(args: argparse.Namespace) -> tuple[torch.nn.Module, str]:
    """The model `--model` and the flags name; prints what was assumed, one line each."""
    import sys

    from pilotnet.model.checkpoint import resolve_model

    model, label, notes = resolve_model(args.model, import_options(args))
    for note in notes:
        print(f"assumed: {note}", file=sys.stderr)
    return model, label
