"""Any model as the explorer runs it: camera frame in, inverse turning radius 1/r (1/m) out.

PilotNet takes a 66x200 YUV crop and outputs 1/r already. A user's own network takes its own crop,
size and colour order and outputs its own quantity (its model card, `pilotnet.model.card`).
`SteeringModel` wraps such a network with its card: its forward pass returns 1/r, so the monitor's
readouts, the shift test and the vehicle paths read every model the same way, and
`model_input` prepares frames as the card says. The conversion is a function of the output alone
(1/r = tan(k * y) / L for an angle), so the saliency methods still see the network's own layers:
the wrapper adds no module of its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from pilotnet.model.card import InputSpec, ModelCard, OutputSpec
from pilotnet.model.preprocess import INPUT_HEIGHT, INPUT_WIDTH, to_network_input
from pilotnet.model.roi import Roi

if TYPE_CHECKING:
    from pilotnet.model.formats import LoadedModel

# PilotNet's own input: the card every model without one has.
PILOTNET_INPUT = InputSpec(size=(INPUT_HEIGHT, INPUT_WIDTH), colour="YUV")


def angle_factor(out: OutputSpec) -> tuple[float, float] | None:
    """(k, L) with 1/r = tan(k * y) / L for an angle-like output y; None when y is 1/r already."""
    if out.unit == "1/m":
        return None
    if out.unit == "normalized":
        assert out.full_scale_deg is not None  # OutputSpec checks it
        k = math.radians(out.full_scale_deg)
    else:
        k = math.radians(1.0) if out.unit.endswith("_deg") else 1.0
    if out.unit.startswith("steering_wheel"):
        k /= out.steering_ratio
    return k, out.wheelbase_m


class SteeringModel(nn.Module):
    """A network and its card: (B, C, h, w) prepared as the card says -> (B, 1) 1/r in 1/m."""

    def __init__(self, net: nn.Module, card: ModelCard, label: str = "", notes: Sequence[str] = ()):
        super().__init__()
        self.net = net
        self.card = card
        self.roi = card.input.crop  # the default ROI, as PilotNet's checkpoints carry theirs
        self.label = label
        self.notes = tuple(notes)  # what the file did not say and was assumed
        self._factor = angle_factor(card.output)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.net(x)  # (B, 1) in the card's unit
        if self._factor is None:
            return y
        k, wheelbase = self._factor
        return torch.tan(y * k) / wheelbase


def steering_model(loaded: LoadedModel) -> nn.Module:
    """What the explorer runs for a model file: PilotNet as it is, anything else wrapped."""
    from pilotnet.model.network import PilotNet

    if isinstance(loaded.model, PilotNet):
        loaded.model.roi = loaded.card.input.crop
        return loaded.model.eval()
    return SteeringModel(loaded.model.eval(), loaded.card, loaded.kind, loaded.notes).eval()


def describe_model(model: nn.Module) -> list[str]:
    """What the explorer says about a model: its input, its output and what was assumed."""
    spec = input_spec(model)
    c = spec.crop
    lines = [
        f"input {spec.size[0]}x{spec.size[1]} {spec.colour}, cropped at left {c.left:g}, "
        f"top {c.top:g}, width {c.width:g}, height {c.height:g} of the frame"
    ]
    card = getattr(model, "card", None)
    out = card.output if isinstance(card, ModelCard) else OutputSpec()
    lines.append(f"output: {out.describe()}")
    lines += [f"assumed: {n}" for n in getattr(model, "notes", ())]
    return lines


def input_spec(model: nn.Module) -> InputSpec:
    """The crop, size and colour a model takes: its card's, else PilotNet's with its ROI."""
    card = getattr(model, "card", None)
    if isinstance(card, ModelCard):
        return card.input
    roi = getattr(model, "roi", None)
    return InputSpec(crop=roi if isinstance(roi, Roi) else Roi(), size=PILOTNET_INPUT.size)


def input_size(model: nn.Module) -> tuple[int, int]:
    """(height, width) of the model's input."""
    return input_spec(model).size


def model_input(
    model: nn.Module, frames: np.ndarray | list[np.ndarray], roi: Roi | None = None
) -> torch.Tensor:
    """uint8 RGB camera frames -> float (B, 3, h, w) for `model`, cropped to `roi` (default: its own)."""
    spec = input_spec(model)
    return to_network_input(frames, roi or spec.crop, size=spec.size, colour=spec.colour)
