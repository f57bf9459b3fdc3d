"""`pilotnet import model SRC --out DST.pt`: another framework's model as a self-describing checkpoint."""

from __future__ import annotations

import argparse
from pathlib import Path

from pilotnet.commands.args import check_output_file
from pilotnet.commands.model_flags import add_model_flags, import_options


def register_kind(kinds: argparse._SubParsersAction) -> None:
    m = kinds.add_parser(
        "model",
        help="a Keras .h5, PyTorch state_dict, TorchScript or torch.export file -> checkpoint",
        description=(
            "Rebuild another framework's PilotNet-like model and write it, with its preprocessing "
            "and output unit (the model card), as one checkpoint. What the file cannot say is "
            "taken from the paper or from the flags, and each assumption is printed. "
            "serve, saliency and evaluate take the same files and flags directly."
        ),
    )
    m.add_argument("src", metavar="SRC", help="the model file")
    m.add_argument("-o", "--out", required=True, type=Path, help="the checkpoint to write (.pt)")
    m.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    add_model_flags(m)
    m.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pilotnet.model.formats import model_info, open_model, save_chain_checkpoint

    src = Path(args.src)
    check_output_file(args.out, args.overwrite, [src])
    loaded = open_model(src, import_options(args))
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
