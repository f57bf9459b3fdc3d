"""Any model file, by what its bytes say: the project's checkpoints, Keras `.h5`, PyTorch
state_dicts, TorchScript and `torch.export` archives; and the self-describing checkpoint an
imported model is written to.

An imported checkpoint is a plain dict (read back with `weights_only=True`):

    format: "pilotnet-checkpoint", version: 2, architecture: "Chain",
    chain: the architecture as plain data (`chain.chain_spec`), state_dict: the weights,
    card: the model card (`card.ModelCard.to_dict`), provenance: {source, kind, notes, date}
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
from torch import nn

from pilotnet.atomic import write_atomically
from pilotnet.errors import CheckpointError
from pilotnet.model.card import (
    CardError,
    InputSpec,
    ModelCard,
    OutputSpec,
    card_beside,
    read_card,
)
from pilotnet.model.chain import ChainNet, chain_from_spec, chain_spec
from pilotnet.model.exported import archive_kind
from pilotnet.model.roi import Roi
from pilotnet.options import Colour, OutputUnit

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
CHAIN_VERSION = 2


@dataclass
class LoadedModel:
    """A model from any supported file, with its card and what was assumed on the way."""

    model: nn.Module
    card: ModelCard
    kind: str  # "pilotnet checkpoint", "imported checkpoint", "keras h5", "state_dict", ...
    path: Path
    notes: list[str] = field(default_factory=list)

    @property
    def input_shape(self) -> tuple[int, int, int]:
        return (3, *self.card.input.size)


@dataclass(frozen=True)
class ImportOptions:
    """What a file cannot say about itself (flags of `pilotnet import model`)."""

    normalize: str | None = None
    activation: str | None = None
    input_size: tuple[int, int] | None = None
    strides: list[int] | None = None
    card: ModelCard | None = None  # a card given; else one beside the weights, else the default
    # Single card fields from the command line, over whichever card was found.
    crop: Roi | None = None
    colour: Colour | None = None
    output_unit: OutputUnit | None = None
    full_scale_deg: float | None = None

    def overrides_card(self) -> bool:
        return any(
            v is not None for v in (self.crop, self.colour, self.output_unit, self.full_scale_deg)
        )


def sniff(path: Path) -> str:
    """'hdf5', 'torchscript', 'torch.export' or 'torch' (a torch.save file) from the bytes."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
    if head == HDF5_MAGIC:
        return "hdf5"
    kind = archive_kind(path)
    return kind if kind in ("torchscript", "torch.export") else "torch"


def _card_for(
    path: Path, options: ImportOptions, shape: tuple[int, int, int] | None
) -> tuple[ModelCard, list[str]]:
    """The given card, or the one beside the weights, else a default of the model's input size."""
    size = shape[1:] if shape else (66, 200)
    if options.card is not None:
        card, notes = options.card, []
    elif (found := card_beside(path)) is not None:
        card, notes = read_card(found), [f"model card read from {found}"]
    elif options.overrides_card():
        card, notes = ModelCard(InputSpec(size=(size[0], size[1]), colour="RGB")), []
    else:
        card = ModelCard(InputSpec(size=(size[0], size[1]), colour="RGB"))
        notes = [
            "no model card: assumed the whole-width default crop, RGB and an output in 1/m "
            "(give --card or the --crop/--colour/--output-unit flags)"
        ]
    if options.overrides_card():
        card = _with_flags(path, card, options)
    if shape is not None and tuple(card.input.size) != tuple(shape[1:]):
        raise CheckpointError(
            f"{path}: the card says input {card.input.size[0]}x{card.input.size[1]} but the model "
            f"takes {shape[1]}x{shape[2]}"
        )
    return card, notes


def _with_flags(path: Path, card: ModelCard, o: ImportOptions) -> ModelCard:
    """`card` with the fields the command line gave replaced; errors name the file."""
    inp, out = card.input, card.output
    try:
        return ModelCard(
            InputSpec(o.crop or inp.crop, inp.size, o.colour or inp.colour, inp.normalize),
            OutputSpec(
                o.output_unit or out.unit,
                o.full_scale_deg or out.full_scale_deg,
                out.wheelbase_m,
                out.steering_ratio,
            ),
        )
    except ValueError as e:
        raise CheckpointError(f"{path}: {e}") from None


def open_model(path: str | os.PathLike, options: ImportOptions | None = None) -> LoadedModel:
    """A model from any supported file (see the module docstring), in eval mode on the CPU."""
    from pilotnet.model import checkpoint, exported, keras, state_dict

    p, opts = Path(path), options or ImportOptions()
    if not p.is_file():
        raise CheckpointError(f"{p}: no such file")
    kind = sniff(p)
    if kind == "hdf5":
        k = keras.load_keras_h5(p, normalize=opts.normalize)
        card, notes = _card_for(p, opts, k.input_shape)
        return LoadedModel(k.model, card, "keras h5", p, k.notes + notes)
    if kind in ("torchscript", "torch.export"):
        e = exported.load_exported(
            p, opts.activation, opts.normalize, opts.input_size, opts.strides
        )
        card, notes = _card_for(p, opts, e.input_shape)
        return LoadedModel(e.model, card, e.kind, p, e.notes + notes)
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
    except Exception:  # not a plain torch file; the state_dict reader says what it is
        blob = None
    if isinstance(blob, dict) and blob.get("format") == "pilotnet-checkpoint":
        if blob.get("architecture") == "Chain":
            loaded = load_chain_checkpoint(p)
            if opts.card is not None or opts.overrides_card():
                given = replace(opts, card=opts.card or loaded.card)  # flags over the stored card
                loaded.card, _ = _card_for(p, given, (3, *loaded.card.input.size))
            return loaded
        ckpt = checkpoint.load_checkpoint(p)
        return LoadedModel(
            ckpt.model, ModelCard(InputSpec(crop=ckpt.roi)), "pilotnet checkpoint", p
        )
    s = state_dict.load_state_dict_model(
        p, opts.strides, opts.activation, opts.input_size, opts.normalize
    )
    card, notes = _card_for(p, opts, s.input_shape)
    return LoadedModel(s.model, card, "state_dict", p, s.notes + notes)


def save_chain_checkpoint(path: str | os.PathLike, loaded: LoadedModel) -> Path:
    """Write an imported model as a self-describing checkpoint, atomically."""
    if not isinstance(loaded.model, ChainNet):
        raise CheckpointError(f"{loaded.path}: a {loaded.kind} is already a project checkpoint")
    blob = {
        "format": "pilotnet-checkpoint",
        "version": CHAIN_VERSION,
        "architecture": "Chain",
        "chain": chain_spec(loaded.model),
        "state_dict": {k: v.detach().cpu() for k, v in loaded.model.state_dict().items()},
        "card": loaded.card.to_dict(),
        "provenance": {
            "source": str(loaded.path),
            "kind": loaded.kind,
            "notes": list(loaded.notes),
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        },
    }
    return write_atomically(Path(path), lambda tmp: torch.save(blob, tmp))


def load_chain_checkpoint(path: str | os.PathLike) -> LoadedModel:
    """Read back what `save_chain_checkpoint` wrote; errors name the file."""
    p = Path(path)
    try:
        blob = torch.load(p, map_location="cpu", weights_only=True)
        model = chain_from_spec(blob["chain"])
        model.load_state_dict(blob["state_dict"])
        card = ModelCard.from_dict(blob["card"], str(p))
    except CardError:
        raise
    except Exception as e:  # missing keys, foreign layers, weights that do not fit
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{p}: not a readable imported checkpoint ({first})") from None
    prov = blob.get("provenance", {})
    notes = [f"imported from {prov.get('source', '?')} ({prov.get('kind', '?')})"]
    return LoadedModel(
        model.eval(), card, "imported checkpoint", p, notes + list(prov.get("notes", []))
    )


def model_info(loaded: LoadedModel) -> dict:
    """What `pilotnet info MODEL --json` prints: format, layers, parameters, input, card."""
    from pilotnet.model.describe import describe_layers

    layers = describe_layers(loaded.model, loaded.input_shape)
    return {
        "path": str(loaded.path),
        "format": loaded.kind,
        "parameters": sum(p.numel() for p in loaded.model.parameters()),
        "input": {
            "channels": 3,
            "height": loaded.card.input.size[0],
            "width": loaded.card.input.size[1],
        },
        "card": loaded.card.to_dict(),
        "output": loaded.card.output.describe(),
        "layers": [layer.to_dict() for layer in layers],
        "notes": list(loaded.notes),
    }
