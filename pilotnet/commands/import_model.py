"""`pilotnet import model SRC --out DST.pt`: another framework's model as a self-describing checkpoint."""

from __future__ import annotations

import argparse
from pathlib import Path

from pilotnet.commands.args import check_output_file, positive_float
from pilotnet.errors import CheckpointError
from pilotnet.options import COLOURS, OUTPUT_UNITS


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


def register_kind(kinds: argparse._SubParsersAction) -> None:
    m = kinds.add_parser(
        "model",
        help="a Keras .h5, PyTorch state_dict, TorchScript, torch.export or ONNX file -> checkpoint",
        description=(
            "Rebuild another framework's PilotNet-like model and write it, with its preprocessing "
            "and output unit (the model card), as one checkpoint. What the file cannot say is "
            "taken from the paper or from the flags, and each assumption is printed."
        ),
    )
    m.add_argument("src", metavar="SRC", help="the model file")
    m.add_argument("-o", "--out", required=True, type=Path, help="the checkpoint to write (.pt)")
    m.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    m.add_argument(
        "--card", type=Path, default=None, help="a model.toml card (default: one beside SRC)"
    )
    m.add_argument(
        "--normalize",
        default=None,
        help="what a Lambda layer or the data pipeline did, e.g. 'x/127.5-1'",
    )
    m.add_argument("--activation", default=None, help="relu, leaky_relu[:slope], elu or tanh")
    m.add_argument(
        "--input-size",
        type=_size,
        default=None,
        metavar="HxW",
        help="the input the model was trained on",
    )
    m.add_argument(
        "--strides", type=_strides, default=None, help="one stride per conv layer, e.g. 2,2,2,1,1"
    )
    m.add_argument(
        "--crop", default=None, metavar="L,T,W,H", help="crop box as fractions of the camera frame"
    )
    m.add_argument(
        "--colour",
        choices=COLOURS,
        default=None,
        help="channel order the model takes",
    )
    m.add_argument(
        "--output-unit", choices=OUTPUT_UNITS, default=None, help="what the output means"
    )
    m.add_argument(
        "--full-scale-deg",
        type=positive_float(90.0, "deg"),
        default=None,
        help="for 'normalized': the road-wheel angle of 1.0",
    )
    m.set_defaults(func=run)


def _card(args: argparse.Namespace, size: tuple[int, int]):
    """The card from --card and the flags (for a model of input `size`), or None if neither."""
    from pilotnet.model.card import InputSpec, ModelCard, OutputSpec, read_card
    from pilotnet.model.roi import Roi

    flags = (args.crop, args.colour, args.output_unit, args.full_scale_deg)
    if args.card is None and all(v is None for v in flags):
        return None
    base = (
        read_card(args.card)
        if args.card
        else ModelCard(InputSpec(size=size or (66, 200), colour="RGB"))
    )
    inp, out = base.input, base.output
    try:
        crop = Roi.parse(args.crop) if args.crop else inp.crop
        inp = InputSpec(crop, inp.size, args.colour or inp.colour, inp.normalize)
        out = OutputSpec(
            args.output_unit or out.unit,
            args.full_scale_deg or out.full_scale_deg,
            out.wheelbase_m,
            out.steering_ratio,
        )
    except ValueError as e:
        raise CheckpointError(f"{args.src}: {e}") from None
    return ModelCard(inp, out)


def run(args: argparse.Namespace) -> int:
    from pilotnet.model.formats import ImportOptions, model_info, open_model, save_chain_checkpoint

    src = Path(args.src)
    check_output_file(args.out, args.overwrite, [src])
    opts = ImportOptions(args.normalize, args.activation, args.input_size, args.strides)
    loaded = open_model(src, opts)
    card = _card(args, loaded.card.input.size)
    if card is not None:
        if tuple(card.input.size) != tuple(loaded.card.input.size):
            size = "x".join(map(str, card.input.size))
            raise CheckpointError(
                f"{args.card}: the card says input {size}; the model takes another"
            )
        loaded.card = card
        loaded.notes = [n for n in loaded.notes if not n.startswith("no model card")]
    info = model_info(loaded)
    out = save_chain_checkpoint(args.out, loaded)
    convs = sum(1 for layer in info["layers"] if layer["kind"] == "conv")
    print(
        f"{src} ({loaded.kind}): {convs} conv layers, {info['parameters']:,} parameters, input "
        f"{info['input']['height']}x{info['input']['width']} {loaded.card.input.colour}, output "
        f"{info['output']}"
    )
    for note in loaded.notes:
        print(f"assumed: {note}")
    print(f"wrote {out}")
    return 0
