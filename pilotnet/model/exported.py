"""TorchScript files and `torch.export` archives, rebuilt as plain modules and checked against them.

Neither kind of file can be explained as it is: a TorchScript module takes no forward hooks, and
an exported program is a graph of aten calls with no Conv2d modules left. Both keep the original
module names in their weights, so the network is rebuilt from those as a state_dict would be
(`pilotnet.model.state_dict`), and the rebuilt module must give the file's own outputs on random
inputs before it is used: what the weights cannot say (the activation, a normalisation without
parameters) is tried from the usual choices until the outputs agree, and a network that is not a
plain chain of conv and dense layers is refused instead of being explained wrongly.

An exported program records its example input, so its input size is known; a TorchScript file's
is inferred as for a state_dict.
"""

from __future__ import annotations

import itertools
import os
import zipfile
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from pilotnet.errors import CheckpointError
from pilotnet.model.chain import ChainNet
from pilotnet.model.state_dict import rebuild

ACTIVATIONS = ("relu", "leaky_relu", "elu", "tanh")
NORMALIZATIONS = ("none", "x/127.5-1", "x/255-0.5", "x/255")
TOLERANCE = 1e-4  # max |rebuilt - original| relative to the outputs' spread


@dataclass
class ExportedImport:
    """A rebuilt module, checked against the file's own program."""

    model: ChainNet
    input_shape: tuple[int, int, int]
    kind: str  # "torchscript" or "torch.export"
    activation: str
    normalize: str
    max_error: float  # largest |rebuilt - original| on the check inputs
    notes: list[str] = field(default_factory=list)


@dataclass
class _Program:
    kind: str  # "torchscript" or "torch.export"
    run: Any  # the file's own callable
    weights: OrderedDict[str, torch.Tensor]
    example: tuple[int, ...] | None = None  # an exported program's input shape
    strides: list[int] | None = None  # per conv, where the file records them
    paddings: list[int] | None = None


def _conv_params(convs: list[tuple[Any, Any]]) -> tuple[list[int] | None, list[int] | None]:
    """Square strides and paddings, or None where any is missing or not square."""
    try:
        s = [_square(st) for st, _ in convs]
        p = [_square(pd) for _, pd in convs]
    except (TypeError, ValueError):
        return None, None
    return (s, p) if convs else (None, None)


def _square(v: Any) -> int:
    a, b = (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))
    if a != b:
        raise ValueError("not square")
    return int(a)


def archive_kind(path: Path) -> str | None:
    """'torchscript', 'torch.export', 'zip' (another zip, e.g. a torch.save file) or None."""
    if not zipfile.is_zipfile(path):
        return None
    names = zipfile.ZipFile(path).namelist()
    if any("/code/" in n for n in names):
        return "torchscript"
    if any("serialized_exported_program" in n or n.endswith("/models/model.json") for n in names):
        return "torch.export"
    return "zip"


def _program(path: Path) -> _Program:
    """The program of a TorchScript or export file, with what it records of its convs."""
    kind = archive_kind(path)
    if kind is None:
        raise CheckpointError(f"{path}: not a TorchScript or torch.export archive (not a zip file)")
    if kind == "torchscript":
        try:
            ts = torch.jit.load(str(path), map_location="cpu").eval()
        except RuntimeError as e:
            raise CheckpointError(
                f"{path}: a damaged TorchScript file ({str(e).splitlines()[0]})"
            ) from None
        leaves = [m for m in ts.modules() if getattr(m, "original_name", "") == "Conv2d"]
        strides, paddings = _conv_params(
            [(m.stride, m.padding) for m in leaves if hasattr(m, "stride")]
        )
        if len(leaves) != len(strides or []):  # traced files keep no conv attributes
            strides = paddings = None
        return _Program("torchscript", ts, OrderedDict(ts.state_dict()), None, strides, paddings)
    try:
        ep = torch.export.load(str(path))
    except Exception as e:  # the export loader raises many kinds for foreign archives
        raise CheckpointError(
            f"{path}: not a TorchScript or torch.export archive ({type(e).__name__}: {e})"
        ) from None
    gm = ep.module()
    shapes = [
        n.meta["val"].shape for n in gm.graph.nodes if n.op == "placeholder" and "val" in n.meta
    ]
    shape = tuple(int(s) for s in shapes[0]) if len(shapes) == 1 else None
    convs = [
        n.args for n in gm.graph.nodes if n.op == "call_function" and "conv2d" in str(n.target)
    ]
    strides, paddings = _conv_params(
        [(a[3] if len(a) > 3 else 1, a[4] if len(a) > 4 else 0) for a in convs]
    )
    return _Program("torch.export", gm, OrderedDict(gm.state_dict()), shape, strides, paddings)


def _max_error(a: torch.Tensor, b: torch.Tensor) -> float:
    scale = max(float(b.abs().max()), 1e-6)
    return float((a - b).abs().max()) / scale


def load_exported(
    path: str | os.PathLike,
    activation: str | None = None,
    normalize: str | None = None,
    input_size: tuple[int, int] | None = None,
    strides: list[int] | None = None,
) -> ExportedImport:
    """Rebuild a TorchScript or torch.export file as a ChainNet that gives the same outputs."""
    p = Path(path)
    prog = _program(p)
    kind, example = prog.kind, prog.example
    if example is not None and input_size is None and len(example) == 4:
        input_size = (example[2], example[3])
    strides = strides or prog.strides
    acts = [activation] if activation else list(ACTIVATIONS)
    norms = [normalize] if normalize else list(NORMALIZATIONS)
    best: tuple[float, str, str, Any] | None = None
    for act, norm in itertools.product(acts, norms):
        norm_arg = None if norm == "none" else norm
        imp = rebuild(prog.weights, p, strides, act, input_size, norm_arg, prog.paddings)
        # One image per call: an exported program is specialised to its example's batch of 1.
        xs = torch.rand(3, 1, *imp.input_shape, generator=torch.Generator().manual_seed(0)) * 255
        with torch.no_grad():
            err = max(_max_error(imp.model(x), prog.run(x)) for x in xs)
        if best is None or err < best[0]:
            best = (err, act, norm, imp)
        if err <= TOLERANCE:
            break
    assert best is not None
    err, act, norm, imp = best
    if err > TOLERANCE:
        raise CheckpointError(
            f"{p}: the {kind} program is not a plain chain of conv and dense layers with one of the "
            f"activations {', '.join(acts)}: a rebuilt chain differs from it by {err:.2g}"
        )
    notes = [n for n in imp.notes if not n.startswith(("activation assumed", "no normalisation"))]
    if activation is None:
        notes.append(f"activation {act}: the rebuilt chain matches the {kind} program's outputs")
    if normalize is None and norm != "none":
        notes.append(
            f"normalisation {norm}: the rebuilt chain matches the {kind} program's outputs"
        )
    if example is not None:
        notes = [n for n in notes if not n.startswith("input size")]
    return ExportedImport(imp.model, imp.input_shape, kind, act, norm, err, notes)
