"""Checkpoints: one file with the weights, the model's arguments, its preprocessing and provenance.

A checkpoint is a plain dict saved with torch.save and read back with `weights_only=True` (no
pickled code runs on load):

    format: "pilotnet-checkpoint", version: 1, architecture: "PilotNet",
    model_args: PilotNetConfig as a dict, state_dict: the weights,
    preprocess: {roi: fractions, color_space, input_size, output_unit},
    provenance: {data, date, steps, ...}, plus optional training state for resuming.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from pilotnet.atomic import write_atomically
from pilotnet.errors import CheckpointError
from pilotnet.model.network import PilotNet, PilotNetConfig
from pilotnet.model.preprocess import COLOR_SPACE, INPUT_HEIGHT, INPUT_WIDTH, Roi
from pilotnet.options import UNTRAINED, UNTRAINED_SEED
from pilotnet.resources import package_path

if TYPE_CHECKING:
    from pilotnet.model.formats import ImportOptions

FORMAT = "pilotnet-checkpoint"
VERSION = 1
SHIPPED_MODEL = package_path("pilotnet", "weights", "pilotnet.pt")


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model in eval mode plus what is needed to feed and describe it."""

    model: PilotNet
    roi: Roi
    provenance: dict = field(default_factory=dict)
    path: Path | None = None
    extra: dict = field(default_factory=dict)  # e.g. optimizer state and step for resuming


def save_checkpoint(
    path: str | os.PathLike,
    model: PilotNet,
    roi: Roi,
    provenance: dict | None = None,
    extra: dict | None = None,
) -> Path:
    """Write a checkpoint atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prov = {"date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    prov.update(provenance or {})
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "architecture": "PilotNet",
        "model_args": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "preprocess": {
            "roi": roi.to_dict(),
            "color_space": COLOR_SPACE,
            "input_size": [INPUT_HEIGHT, INPUT_WIDTH],
            "output_unit": "1/m (inverse turning radius)",
        },
        "provenance": prov,
        "extra": extra or {},
    }
    return write_atomically(path, lambda tmp: torch.save(blob, tmp))


def load_checkpoint(path: str | os.PathLike | None = None) -> Checkpoint:
    """Read a checkpoint; `None` means the model that ships with the project."""
    path = Path(path) if path is not None else SHIPPED_MODEL
    if not path.exists():
        if path == SHIPPED_MODEL:
            raise CheckpointError(
                f"{path}: the shipped model is missing; build it with `pilotnet train --ship` "
                "or pass --model FILE"
            )
        raise CheckpointError(f"{path}: no such file")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for non-checkpoint files
        reason = str(e).strip().splitlines()[0][:120] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path}: not a PilotNet checkpoint ({reason})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a PilotNet checkpoint (no '{FORMAT}' header)")
    if blob.get("architecture") == "Chain":
        raise CheckpointError(
            f"{path}: an imported model, not a PilotNet checkpoint to train from; `--model` and "
            "pilotnet.model.formats.open_model read it"
        )
    if blob.get("architecture") != "PilotNet":
        raise CheckpointError(f"{path}: architecture is {blob.get('architecture')!r}, not PilotNet")
    if blob.get("version", 0) > VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {blob['version']} is newer than {VERSION}"
        )
    try:
        config = PilotNetConfig.from_dict(blob["model_args"])
        model = PilotNet(config)
        model.load_state_dict(blob["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0][:160]
        raise CheckpointError(
            f"{path}: weights do not fit the PilotNet architecture ({first})"
        ) from None
    model.eval()
    roi = Roi(**blob.get("preprocess", {}).get("roi", {}))
    return Checkpoint(model, roi, blob.get("provenance", {}), path, blob.get("extra", {}))


def load_model(path: str | os.PathLike | None = None) -> PilotNet:
    """The model of a checkpoint in eval mode (`None`: the shipped model), its ROI as `model.roi`."""
    ckpt = load_checkpoint(path)
    ckpt.model.roi = ckpt.roi
    ckpt.model.provenance = ckpt.provenance
    return ckpt.model


def untrained_model(seed: int = UNTRAINED_SEED) -> PilotNet:
    """PilotNet with seeded random weights and the default ROI; the global RNG is left alone."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = PilotNet().eval()
    model.roi = Roi()
    model.provenance = {"data": f"none: untrained, torch.manual_seed({seed})"}
    return model


def resolve_model(
    spec: str | os.PathLike | None, options: ImportOptions | None = None
) -> tuple[torch.nn.Module, str, list[str]]:
    """The model a `--model` argument names, a label saying what it is, and what was assumed.

    None is the shipped model, "untrained" a seeded random PilotNet, anything else a model file of
    any kind `open_model` reads (`options`: what the file cannot say). A model that is not PilotNet
    comes wrapped as a `SteeringModel`: its card's input, 1/r out.
    """
    if spec == UNTRAINED:
        return untrained_model(), f"untrained (random weights, seed {UNTRAINED_SEED})", []
    if not spec:
        shipped = f"shipped model ({SHIPPED_MODEL.parent.name}/{SHIPPED_MODEL.name})"
        return load_model(None), shipped, []
    from pilotnet.model.formats import open_model
    from pilotnet.model.steering import steering_model

    loaded = open_model(spec, options)  # CheckpointError naming the file and what is wrong
    if loaded.kind == "pilotnet checkpoint":
        return load_model(spec), str(spec), []
    return steering_model(loaded), f"{spec} ({loaded.kind})", list(loaded.notes)
