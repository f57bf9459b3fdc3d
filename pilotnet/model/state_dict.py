"""PyTorch `state_dict`s of PilotNet-shaped networks, rebuilt from their keys and shapes alone.

Research code saves `torch.save(model.state_dict())` without the class. For a PilotNet-like
network (a chain of conv layers with optional BatchNorm, a flatten, dense layers) the file still
says almost everything: a 4-D `weight` is a Conv2d (out, in, kh, kw), a 2-D one a Linear, a 1-D
`weight` with `running_mean` a BatchNorm; a BatchNorm before the first conv normalises the input.
What it cannot say is taken from the paper unless given:
- strides: 2 for 5x5 kernels, 1 for 3x3 (PilotNet's), or `strides=(2, 2, 2, 1, 1)`;
- the activation, after each conv (after its BatchNorm if it has one) and each dense layer but
  the last: ReLU, or `activation="leaky_relu"` (slope 0.01, PyTorch's default; "leaky_relu:0.2"),
  "elu", "tanh";
- the normalisation, which has no weights and so is not in the file (`normalize="x/127.5-1"`),
  unless a BatchNorm before the first conv does it;
- the input size: the first dense layer's width must equal channels x height x width after the
  convs, which a range of sizes satisfies; without `input_size` one is picked and the note says
  which others fit.

The file is read with `torch.load(weights_only=True)` (no pickled code runs), onto the CPU.
"""

from __future__ import annotations

import os
import re
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from pilotnet.errors import CheckpointError
from pilotnet.model.chain import Affine, ChainNet, Normalization

_NESTED_KEYS = ("state_dict", "model_state_dict", "model", "net", "network")


@dataclass
class StateDictImport:
    """A rebuilt model, the input size it takes and what was assumed."""

    model: ChainNet
    input_shape: tuple[int, int, int]  # (C, H, W)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Layer:
    prefix: str
    kind: str  # "conv", "linear", "bn"
    tensors: dict[str, torch.Tensor]


def load_failure(e: Exception) -> str:
    """Why torch.load refused a file, in a few words on one line (torch's own runs to paragraphs,
    and suggests `weights_only=False`, which would run whatever code the file holds)."""
    text = str(e)
    if "Weights only load failed" in text:
        if "Unsupported operand" in text or "Unsupported global" not in text:
            return "its bytes are not a torch.save file"
        return "it holds Python objects besides tensors; such files are not unpickled here"
    first = text.strip().splitlines()[0][:160] if text.strip() else ""
    return f"{type(e).__name__}: {first}" if first else type(e).__name__


def read_state_dict(path: Path) -> OrderedDict[str, torch.Tensor]:
    """The tensors of a state_dict file (or of one nested under 'state_dict', 'model', ...)."""
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for a foreign or damaged file
        raise CheckpointError(f"{path}: not a PyTorch weights file ({load_failure(e)})") from None
    for key in _NESTED_KEYS:
        if isinstance(obj, dict) and isinstance(obj.get(key), dict):
            obj = obj[key]
            break
    if (
        not isinstance(obj, dict)
        or not obj
        or not all(isinstance(v, torch.Tensor) for v in obj.values())
    ):
        raise CheckpointError(f"{path}: not a state_dict (a mapping of names to tensors)")
    # DataParallel and torch.compile prefix every key.
    return OrderedDict((re.sub(r"^(module\.|_orig_mod\.)+", "", k), v) for k, v in obj.items())


def _layers(sd: OrderedDict[str, torch.Tensor], path: Path) -> list[_Layer]:
    groups: OrderedDict[str, dict[str, torch.Tensor]] = OrderedDict()
    for key, t in sd.items():
        prefix, _, name = key.rpartition(".")
        groups.setdefault(prefix, {})[name] = t
    layers = []
    for prefix, ts in groups.items():
        w = ts.get("weight")
        if "running_mean" in ts and w is not None and w.ndim == 1:
            kind = "bn"
        elif w is not None and w.ndim == 4:
            kind = "conv"
        elif w is not None and w.ndim == 2:
            kind = "linear"
        else:
            shapes = {k: tuple(v.shape) for k, v in ts.items()}
            raise CheckpointError(f"{path}: cannot tell what layer {prefix!r} is ({shapes})")
        layers.append(_Layer(prefix, kind, ts))
    return layers


def parse_activation(text: str) -> nn.Module:
    """'relu', 'leaky_relu' or 'leaky_relu:SLOPE', 'elu', 'tanh' -> a module."""
    name, _, arg = text.lower().partition(":")
    if name == "relu":
        return nn.ReLU()
    if name == "leaky_relu":
        return nn.LeakyReLU(float(arg) if arg else 0.01)
    if name == "elu":
        return nn.ELU(float(arg) if arg else 1.0)
    if name == "tanh":
        return nn.Tanh()
    raise ValueError(f"activation {text!r} is not relu, leaky_relu[:slope], elu or tanh")


def _conv_out(n: int, c: nn.Conv2d, axis: int) -> int:
    pad = c.padding[axis] if isinstance(c.padding, tuple) else 0
    return (n + 2 * int(pad) - c.kernel_size[axis]) // c.stride[axis] + 1


def _flat_size(convs: list[nn.Conv2d], h: int, w: int) -> int:
    for c in convs:
        h, w = _conv_out(h, c, 0), _conv_out(w, c, 1)
        if h < 1 or w < 1:
            return -1
    return convs[-1].out_channels * h * w if convs else -1


def _out_size(convs: list[nn.Conv2d], n: int, axis: int) -> int:
    for c in convs:
        n = _conv_out(n, c, axis)
        if n < 1:
            return 0
    return n


def _input_size(convs: list[nn.Conv2d], flat: int, path: Path) -> tuple[tuple[int, int], str]:
    """An (H, W) whose conv output flattens to `flat` features, and a note on what else fits.

    Many sizes fit (each conv's floor division hides a pixel or more): a one-row output as in
    PilotNet (1x18) is preferred, then the size nearest PilotNet's 66x200.
    """
    channels = convs[-1].out_channels
    rows = {h: _out_size(convs, h, 0) for h in range(8, 1000)}
    cols = {w: _out_size(convs, w, 1) for w in range(8, 2000)}
    fits = [
        (ho != 1, abs(h - 66) + abs(w - 200), h, w, ho, wo)
        for h, ho in rows.items()
        if ho and flat % (channels * ho) == 0
        for w, wo in cols.items()
        if wo == flat // (channels * ho)
    ]
    if not fits:
        raise CheckpointError(
            f"{path}: no input size makes the convs give the {flat} features the first dense layer "
            "takes: the strides or layers are not PilotNet's (give strides)"
        )
    best = min(fits)
    h, w, ho, wo = best[2:]
    same = [f for f in fits if f[4:] == (ho, wo)]
    hs, ws = sorted({f[2] for f in same}), sorted({f[3] for f in same})
    note = (
        f"input size {h}x{w} assumed: any of {hs[0]}-{hs[-1]} x {ws[0]}-{ws[-1]} gives the first "
        f"dense layer its {flat} features ({channels}x{ho}x{wo})"
    )
    if len({f[4:] for f in fits}) > 1:
        note += ", and so do other sizes"
    return (h, w), note + ": give the input size the model was trained on"


def _build(
    layers: list[_Layer],
    strides: list[int] | None,
    act: str,
    path: Path,
    paddings: list[int] | None = None,
) -> tuple[nn.Module, list[nn.Module], list[nn.Module], list[str]]:
    normalize: nn.Module = nn.Identity()
    features: list[nn.Module] = []
    head: list[nn.Module] = []
    convs = [layer for layer in layers if layer.kind == "conv"]
    if strides is not None and len(strides) != len(convs):
        raise CheckpointError(f"{path}: {len(strides)} strides given for {len(convs)} conv layers")
    notes = []
    n_conv = 0
    for i, layer in enumerate(layers):
        t = layer.tensors
        nxt = layers[i + 1].kind if i + 1 < len(layers) else None
        if layer.kind == "conv":
            out_c, in_c, kh, kw = t["weight"].shape
            s = strides[n_conv] if strides else (2 if kh >= 5 else 1)
            pad = paddings[n_conv] if paddings else 0
            conv = nn.Conv2d(in_c, out_c, (kh, kw), s, pad, bias="bias" in t)
            features.append(conv)
            n_conv += 1
            if nxt != "bn":
                features.append(parse_activation(act))
        elif layer.kind == "bn":
            bn_cls = nn.BatchNorm1d if head else nn.BatchNorm2d
            bn = bn_cls(t["weight"].shape[0])
            if not features and not head:
                normalize = bn  # a BatchNorm before the first conv normalises the input
            else:
                (head if head else features).append(bn)
                (head if head else features).append(parse_activation(act))
        else:
            if not head:
                head.append(nn.Flatten())
            out_f, in_f = t["weight"].shape
            head.append(nn.Linear(in_f, out_f, bias="bias" in t))
            if nxt == "linear":
                head.append(parse_activation(act))
    if strides is None and convs:
        notes.append(
            "strides assumed from the kernels as in PilotNet (2 for 5x5, 1 for 3x3): give strides "
            "to say otherwise"
        )
    return normalize, features, head, notes


def load_state_dict_model(
    path: str | os.PathLike,
    strides: list[int] | None = None,
    activation: str | None = None,
    input_size: tuple[int, int] | None = None,
    normalize: str | None = None,
) -> StateDictImport:
    """Rebuild a PilotNet-shaped network from a state_dict file; see the module docstring."""
    p = Path(path)
    return rebuild(read_state_dict(p), p, strides, activation, input_size, normalize)


def rebuild(
    sd: OrderedDict[str, torch.Tensor],
    p: Path,
    strides: list[int] | None = None,
    activation: str | None = None,
    input_size: tuple[int, int] | None = None,
    normalize: str | None = None,
    paddings: list[int] | None = None,
) -> StateDictImport:
    """Rebuild from tensors already read (`p` names their file in messages)."""
    layers = _layers(sd, p)
    kinds = [layer.kind for layer in layers]
    last_conv = max((i for i, k in enumerate(kinds) if k == "conv"), default=-1)
    if last_conv < 0 or "linear" not in kinds or kinds.index("linear") < last_conv:
        raise CheckpointError(f"{p}: not a chain of conv layers followed by dense layers ({kinds})")
    norm_module, features, head, notes = _build(layers, strides, activation or "relu", p, paddings)
    if activation is None:
        notes.append("activation assumed ReLU (the paper's): give activation to say otherwise")
    if normalize is not None:
        if not isinstance(norm_module, nn.Identity):
            raise CheckpointError(f"{p}: the model normalises its input with a BatchNorm already")
        n = Normalization.parse(normalize)
        norm_module = Affine(n.scale, n.offset)
    elif isinstance(norm_module, nn.Identity):
        notes.append(
            "no normalisation in the file: pixels go in as 0..255 unless normalize is given"
        )
    model = ChainNet(norm_module, nn.Sequential(*features), nn.Sequential(*head))
    missing, unexpected = _load(model, layers)
    if missing or unexpected:
        raise CheckpointError(
            f"{p}: weights do not fit the rebuilt layers ({missing or unexpected})"
        )
    convs = [m for m in features if isinstance(m, nn.Conv2d)]
    first_dense = next(m for m in head if isinstance(m, nn.Linear))
    in_c = convs[0].in_channels
    if input_size is None:
        input_size, note = _input_size(convs, first_dense.in_features, p)
        notes.append(note)
    elif _flat_size(convs, *input_size) != first_dense.in_features:
        raise CheckpointError(
            f"{p}: input {input_size[0]}x{input_size[1]} gives {_flat_size(convs, *input_size)} "
            f"features after the convs, but the first dense layer takes {first_dense.in_features}"
        )
    last = [m for m in head if isinstance(m, nn.Linear)][-1]
    if last.out_features != 1:
        raise CheckpointError(
            f"{p}: the model has {last.out_features} outputs, not one steering value"
        )
    return StateDictImport(model.eval(), (in_c, *input_size), notes)


def _load(model: ChainNet, layers: list[_Layer]) -> tuple[list[str], list[str]]:
    """Copy each file layer's tensors into the rebuilt module of the same kind, in order."""
    targets = [
        m
        for m in model.modules()
        if isinstance(m, (nn.Conv2d, nn.Linear, nn.modules.batchnorm._BatchNorm))
    ]
    if len(targets) != len(layers):
        return [f"{len(targets)} layers rebuilt"], [f"{len(layers)} in the file"]
    missing: list[str] = []
    for module, layer in zip(targets, layers, strict=True):
        try:
            module.load_state_dict(layer.tensors, strict=True)
        except RuntimeError as e:
            missing.append(f"{layer.prefix}: {str(e).splitlines()[0]}")
    return missing, []
