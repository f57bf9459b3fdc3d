"""What a model is, layer by layer: kind, channels, kernel, stride, activation and output size.

Found by running one blank input through the model with a forward hook on every leaf module, so
the sizes are the ones the model really produces (PilotNet's 31x98 ... 1x18, an imported Keras
model's own), whatever class wrote it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

_ACTIVATIONS = (nn.ReLU, nn.LeakyReLU, nn.ELU, nn.Tanh, nn.Sigmoid, nn.SiLU, nn.SELU, nn.Softplus)


@dataclass(frozen=True)
class LayerInfo:
    """One leaf module and the size of what it outputs for the model's input."""

    name: str
    kind: str  # "conv", "dense", "batchnorm", "pool", "activation", "flatten", or the class name
    output: tuple[int, ...]  # without the batch dimension, e.g. (24, 31, 98)
    channels: int | None = None  # conv: output channels; dense: units
    kernel: tuple[int, int] | None = None
    stride: tuple[int, int] | None = None
    activation: str | None = None  # for activations: its name (and slope)
    parameters: int = 0

    def to_dict(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v is not None}


def _kind(m: nn.Module) -> str:
    if isinstance(m, nn.Conv2d):
        return "conv"
    if isinstance(m, nn.Linear):
        return "dense"
    if isinstance(m, nn.modules.batchnorm._BatchNorm):
        return "batchnorm"
    if isinstance(m, (nn.MaxPool2d, nn.AvgPool2d)):
        return "pool"
    if isinstance(m, _ACTIVATIONS):
        return "activation"
    if isinstance(m, nn.Flatten) or type(m).__name__.startswith("Flatten"):
        return "flatten"
    return type(m).__name__


def _pair(v: int | tuple[int, ...]) -> tuple[int, int]:
    return (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))


def _info(name: str, m: nn.Module, out: torch.Tensor) -> LayerInfo:
    kind = _kind(m)
    extra: dict = {}
    if isinstance(m, nn.Conv2d):
        extra = {
            "channels": m.out_channels,
            "kernel": _pair(m.kernel_size),
            "stride": _pair(m.stride),
        }
    elif isinstance(m, nn.Linear):
        extra = {"channels": m.out_features}
    elif isinstance(m, (nn.MaxPool2d, nn.AvgPool2d)):
        extra = {"kernel": _pair(m.kernel_size), "stride": _pair(m.stride or m.kernel_size)}
    elif isinstance(m, nn.LeakyReLU):
        extra = {"activation": f"leaky_relu:{m.negative_slope:g}"}
    elif isinstance(m, _ACTIVATIONS):
        extra = {"activation": type(m).__name__.lower()}
    n_params = sum(p.numel() for p in m.parameters(recurse=False))
    return LayerInfo(name, kind, tuple(out.shape[1:]), parameters=n_params, **extra)


def describe_layers(model: nn.Module, input_shape: tuple[int, int, int]) -> list[LayerInfo]:
    """Every leaf module in the order it runs, for one input of `input_shape` (C, H, W)."""
    infos: list[LayerInfo] = []
    names = {m: n for n, m in model.named_modules()}
    hooks = [
        m.register_forward_hook(lambda mod, _i, out: infos.append(_info(names[mod], mod, out)))
        for m in model.modules()
        if not list(m.children()) and isinstance(m, nn.Module)
    ]
    was_training = model.training
    try:
        model.eval()
        with torch.no_grad():
            model(torch.zeros(1, *input_shape))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    return infos
