"""The shape every imported steering model takes: a fixed normaliser, a feature chain, a head.

    ChainNet: (B, C, H, W) pixels 0..255 -> normalize -> features (conv, activation, batch norm,
              pooling, crop ...) -> head (flatten, dense, activation, ...) -> (B, 1)

Models imported from Keras files or PyTorch state_dicts are rebuilt in this form, so every
explanation method finds the conv layers in `features` in forward order, as in PilotNet.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class Normalization:
    """y = x * scale + offset, applied to every pixel value (0..255) before the first conv."""

    scale: float = 1.0
    offset: float = 0.0
    text: str = "none"

    @classmethod
    def parse(cls, text: str) -> Normalization:
        """'none', 'x/A', 'x/A-B', 'x/A+B', 'x*A+B', '(x-A)/B' -> a Normalization."""
        t = text.replace(" ", "").lower()
        num = r"([0-9]*\.?[0-9]+(?:e[-+]?\d+)?)"
        if t in ("none", "x", "identity"):
            return cls(1.0, 0.0, "none")
        if m := re.fullmatch(rf"x/{num}(?:([-+]){num})?", t):
            off = float(m[3]) * (1 if m[2] == "+" else -1) if m[2] else 0.0
            return cls(1.0 / float(m[1]), off, text)
        if m := re.fullmatch(rf"x\*{num}(?:([-+]){num})?", t):
            off = float(m[3]) * (1 if m[2] == "+" else -1) if m[2] else 0.0
            return cls(float(m[1]), off, text)
        if m := re.fullmatch(rf"\(x-{num}\)/{num}", t):
            return cls(1.0 / float(m[2]), -float(m[1]) / float(m[2]), text)
        raise ValueError(
            f"normalisation {text!r} is not one of: none, x/A, x/A-B, x/A+B, x*A+B, (x-A)/B"
        )


class Affine(nn.Module):
    """A fixed normalisation x * scale + offset (a Keras Lambda's job), no parameters."""

    def __init__(self, scale: float = 1.0, offset: float = 0.0):
        super().__init__()
        self.scale, self.offset = float(scale), float(offset)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset


class Crop2d(nn.Module):
    """Keras Cropping2D: drop rows (top, bottom) and columns (left, right)."""

    def __init__(self, top: int, bottom: int, left: int, right: int):
        super().__init__()
        self.box = (top, bottom, left, right)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        t, b, left, r = self.box
        return x[..., t : x.shape[-2] - b, left : x.shape[-1] - r]


class FlattenNHWC(nn.Module):
    """Flatten in Keras's order (H, W, C), so the first dense kernel is used as stored."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.permute(0, 2, 3, 1).flatten(1)  # (B, H * W * C)


class ChainNet(nn.Module):
    """An imported chain: (B, C, H, W) 0..255 -> normalize -> features -> head -> (B, 1)."""

    def __init__(self, normalize: nn.Module, features: nn.Sequential, head: nn.Sequential):
        super().__init__()
        self.normalize, self.features, self.head = normalize, features, head

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(self.normalize(x)))


# --- a ChainNet as plain data, so a checkpoint rebuilds it without pickled classes -------------

_SIMPLE = {
    "ReLU": nn.ReLU,
    "Tanh": nn.Tanh,
    "Sigmoid": nn.Sigmoid,
    "SiLU": nn.SiLU,
    "SELU": nn.SELU,
    "Softplus": nn.Softplus,
    "Identity": nn.Identity,
    "Flatten": nn.Flatten,
    "FlattenNHWC": FlattenNHWC,
}


def _pair(v: int | tuple[int, ...]) -> list[int]:
    return [int(v), int(v)] if isinstance(v, int) else [int(x) for x in v]


def module_spec(m: nn.Module) -> dict:
    """One module of a chain as a JSON-able dict; raises ValueError for a module it cannot write."""
    name = type(m).__name__
    if name in _SIMPLE and type(m) is _SIMPLE[name]:
        return {"type": name}
    if isinstance(m, nn.Conv2d):
        if m.groups != 1 or _pair(m.dilation) != [1, 1] or isinstance(m.padding, str):
            raise ValueError(f"cannot write {m}: grouped, dilated or string padding")
        return {
            "type": "Conv2d",
            "in": m.in_channels,
            "out": m.out_channels,
            "kernel": _pair(m.kernel_size),
            "stride": _pair(m.stride),
            "padding": _pair(m.padding),
            "bias": m.bias is not None,
        }
    if isinstance(m, nn.Linear):
        return {
            "type": "Linear",
            "in": m.in_features,
            "out": m.out_features,
            "bias": m.bias is not None,
        }
    if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
        return {"type": name, "n": m.num_features, "eps": m.eps, "affine": m.affine}
    if isinstance(m, (nn.MaxPool2d, nn.AvgPool2d)):
        return {
            "type": name,
            "kernel": _pair(m.kernel_size),
            "stride": _pair(m.stride or m.kernel_size),
        }
    if isinstance(m, nn.LeakyReLU):
        return {"type": "LeakyReLU", "slope": m.negative_slope}
    if isinstance(m, nn.ELU):
        return {"type": "ELU", "alpha": m.alpha}
    if isinstance(m, nn.ZeroPad2d):
        return {"type": "ZeroPad2d", "pad": list(m.padding)}
    if isinstance(m, Affine):
        return {"type": "Affine", "scale": m.scale, "offset": m.offset}
    if isinstance(m, Crop2d):
        return {"type": "Crop2d", "box": list(m.box)}
    raise ValueError(f"cannot write a {name} into a chain checkpoint")


def module_from_spec(d: dict) -> nn.Module:
    """The module a `module_spec` dict describes; raises ValueError for an unknown or bad one."""
    t = d.get("type")
    try:
        if t in _SIMPLE:
            return _SIMPLE[t]()
        if t == "Conv2d":
            return nn.Conv2d(
                d["in"],
                d["out"],
                tuple(d["kernel"]),
                tuple(d["stride"]),
                tuple(d["padding"]),
                bias=d["bias"],
            )
        if t == "Linear":
            return nn.Linear(d["in"], d["out"], bias=d["bias"])
        if t in ("BatchNorm1d", "BatchNorm2d"):
            return getattr(nn, t)(d["n"], eps=d["eps"], affine=d["affine"])
        if t in ("MaxPool2d", "AvgPool2d"):
            return getattr(nn, t)(tuple(d["kernel"]), tuple(d["stride"]))
        if t == "LeakyReLU":
            return nn.LeakyReLU(float(d["slope"]))
        if t == "ELU":
            return nn.ELU(float(d["alpha"]))
        if t == "ZeroPad2d":
            left, right, top, bottom = (int(v) for v in d["pad"])
            return nn.ZeroPad2d((left, right, top, bottom))
        if t == "Affine":
            return Affine(d["scale"], d["offset"])
        if t == "Crop2d":
            return Crop2d(*(int(v) for v in d["box"]))
    except (KeyError, TypeError) as e:
        raise ValueError(f"layer {d!r} is missing or has a bad field ({e})") from None
    raise ValueError(f"unknown layer type {t!r}")


def chain_spec(model: ChainNet) -> dict:
    """The architecture of a ChainNet as plain data: three lists of module specs."""
    return {
        "normalize": [module_spec(model.normalize)],
        "features": [module_spec(m) for m in model.features],
        "head": [module_spec(m) for m in model.head],
    }


def chain_from_spec(spec: dict) -> ChainNet:
    """A ChainNet with fresh weights from `chain_spec` output (load the state_dict after)."""
    try:
        (norm,) = (module_from_spec(d) for d in spec["normalize"])
        features = nn.Sequential(*(module_from_spec(d) for d in spec["features"]))
        head = nn.Sequential(*(module_from_spec(d) for d in spec["head"]))
    except (KeyError, TypeError) as e:
        raise ValueError(f"not a chain architecture ({e})") from None
    return ChainNet(norm, features, head)
