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
