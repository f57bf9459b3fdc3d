"""Signed evidence: which pixels push the steering left and which push it right, in one overlay.

PilotNet's output 1/r is positive to the left. A gradient method's signed attribution says, per
pixel, whether more of that pixel would raise the output (push left) or lower it (push right);
today's masks show its magnitude only (`sign="abs"`). Here the positive and negative parts are
computed with the method's own `sign="positive"` and `sign="negative"` and put on one common
scale (the larger of the two maxima), so a faint push one way is not drawn as strongly as a firm
push the other way. VisualBackProp has no sign: its feature maps after ReLU are never negative.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from pilotnet.explain.methods import method_spec
from pilotnet.options import Method

LEFT_RGB = np.array([40, 120, 255], np.float32)  # blue: raises 1/r, steers left
RIGHT_RGB = np.array([255, 140, 0], np.float32)  # orange: lowers 1/r, steers right


@dataclass(frozen=True)
class SignedEvidence:
    """Per-pixel evidence for left and right, (B, H, W) in [0, 1] on one scale per image."""

    left: np.ndarray
    right: np.ndarray
    method: str


def _scaled(model: nn.Module, x: torch.Tensor, method: Method, sign: str) -> np.ndarray:
    res = method_spec(method).cls(model).attribute(x, sign)  # type: ignore[arg-type]
    mask = res.mask[:, 0].detach().double().numpy()  # (B, H, W) in [0, 1]
    top = res.raw.detach().double().flatten(1).amax(1).clamp_min(0).numpy()  # (B,) raw maximum
    return mask * top[:, None, None]


def signed_evidence(
    model: nn.Module, x: torch.Tensor, method: Method = "gradient"
) -> SignedEvidence:
    """Left (positive) and right (negative) evidence of a gradient method for inputs `x`."""
    if method == "visualbackprop":
        raise ValueError(
            "VisualBackProp has no sign: its feature maps after ReLU are never negative"
        )
    left = _scaled(model, x, method, "positive")
    right = _scaled(model, x, method, "negative")
    scale = np.maximum(left.reshape(len(left), -1).max(1), right.reshape(len(right), -1).max(1))
    scale = np.where(scale > 0, scale, 1.0)[:, None, None]
    return SignedEvidence(left / scale, right / scale, method)


def signed_overlay(
    rgb: np.ndarray, left: np.ndarray, right: np.ndarray, strength: float = 0.8
) -> np.ndarray:
    """uint8 (H, W, 3) with left evidence blended towards blue and right towards orange."""
    if rgb.shape[:2] != left.shape or left.shape != right.shape:
        raise ValueError(
            f"image {rgb.shape[:2]} and evidence {left.shape}, {right.shape} differ in size"
        )
    out = rgb.astype(np.float32)
    a_l = (strength * np.clip(left, 0, 1))[..., None]
    a_r = (strength * np.clip(right, 0, 1))[..., None]
    out = out * (1 - a_l) + LEFT_RGB * a_l
    out = out * (1 - a_r) + RIGHT_RGB * a_r
    return out.round().clip(0, 255).astype(np.uint8)
