"""Saliency methods as objects built once per model and called per batch, and their registry.

In the spirit of captum's `Attribution(forward_func).attribute(inputs)`: a method's class takes
the model once and keeps what it works out from it (VisualBackProp's plan and deconvolution
matrices, Grad-CAM's layer); `attribute(x, sign)` then explains a batch of network inputs
(B, C, H, W) and returns a `SaliencyResult` whatever the method: a mask (B, 1, H, W) in [0, 1] per
image, the model's output, the method's name and its raw map. The algorithms live in
`pilotnet.explain.visualbackprop` and `pilotnet.explain.saliency`; the classes only bind them.

`REGISTRY` maps each name of `pilotnet.options.Method` to its class and the label a person reads
(the explorer's menu). `compute_saliency(model, x, method)` builds the method for one call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol

import torch
from torch import nn

from pilotnet.explain.saliency import (
    SaliencyResult,
    grad_cam,
    gradient_saliency,
    integrated_gradients,
)
from pilotnet.explain.visualbackprop import (
    VisualBackPropResult,
    conv_relu_layers,
    model_plan,
    visual_backprop_with_plan,
)
from pilotnet.options import (
    DEFAULT_METHOD,
    DEFAULT_SIGN,
    METHODS,
    SIGNS,
    Method,
    Sign,
    check_choice,
)


class SaliencyMethod(Protocol):
    """A saliency method bound to one model: built once (`cls(model)`), called per batch."""

    name: ClassVar[Method]  # the registry's key, also `SaliencyResult.method`

    def __init__(self, model: nn.Module) -> None: ...

    def attribute(self, x: torch.Tensor, sign: Sign = DEFAULT_SIGN) -> SaliencyResult:
        """Saliency of network inputs `x` (B, C, H, W): a mask (B, 1, H, W) in [0, 1] per image."""
        ...


class VisualBackProp:
    """The paper's method; keeps the model's plan (layers, deconvolution matrices per input size).

    Unsigned: `sign` is checked but does not change the mask. A layer swapped after construction
    is still picked up (the plan's key is checked on every call, as `visual_backprop` does).
    """

    name: ClassVar[Method] = "visualbackprop"

    def __init__(self, model: nn.Module) -> None:
        self.model = model
        self.plan = model_plan(model)

    def explain(self, x: torch.Tensor) -> VisualBackPropResult:
        """Everything VisualBackProp computes for the batch (averaged maps, intermediate masks)."""
        self.plan = model_plan(self.model, self.plan)
        return visual_backprop_with_plan(self.model, self.plan, x)

    def attribute(self, x: torch.Tensor, sign: Sign = DEFAULT_SIGN) -> SaliencyResult:
        check_choice(sign, SIGNS, "sign")
        vbp = self.explain(x)
        return SaliencyResult(vbp.mask, vbp.output, self.name, vbp.intermediate[0])


class InputGradient:
    """Input-gradient saliency (Simonyan et al. 2014): dy/dx per pixel under `sign`."""

    name: ClassVar[Method] = "gradient"

    def __init__(self, model: nn.Module) -> None:
        self.model = model

    def attribute(self, x: torch.Tensor, sign: Sign = DEFAULT_SIGN) -> SaliencyResult:
        return gradient_saliency(self.model, x, check_choice(sign, SIGNS, "sign"))


class GradCam:
    """Grad-CAM (Selvaraju et al. 2017) on `layer`, by default the last Conv2d's ReLU, found once."""

    name: ClassVar[Method] = "gradcam"

    def __init__(self, model: nn.Module, layer: nn.Module | None = None) -> None:
        self.model = model
        self.layer = layer if layer is not None else conv_relu_layers(model)[-1][1]

    def attribute(self, x: torch.Tensor, sign: Sign = DEFAULT_SIGN) -> SaliencyResult:
        return grad_cam(self.model, x, check_choice(sign, SIGNS, "sign"), self.layer)


class IntegratedGradients:
    """Integrated gradients (Sundararajan et al. 2017) from `baseline` (default: a black frame)."""

    name: ClassVar[Method] = "integrated_gradients"

    def __init__(
        self, model: nn.Module, baseline: torch.Tensor | None = None, steps: int | None = None
    ) -> None:
        if steps is not None and steps < 1:
            raise ValueError(f"steps must be at least 1, not {steps}")
        self.model, self.baseline, self.steps = model, baseline, steps

    def attribute(self, x: torch.Tensor, sign: Sign = DEFAULT_SIGN) -> SaliencyResult:
        sign = check_choice(sign, SIGNS, "sign")
        return integrated_gradients(self.model, x, sign, self.baseline, self.steps)


@dataclass(frozen=True)
class MethodSpec:
    """One registered method: its name, the label a person reads, and its class."""

    name: Method
    label: str
    cls: type[SaliencyMethod]


REGISTRY: dict[Method, MethodSpec] = {
    s.name: s
    for s in (
        MethodSpec("visualbackprop", "VisualBackProp", VisualBackProp),
        MethodSpec("gradient", "Gradient", InputGradient),
        MethodSpec("gradcam", "Grad-CAM", GradCam),
        MethodSpec("integrated_gradients", "Integrated gradients", IntegratedGradients),
    )
}
# The command line offers pilotnet.options.METHODS without importing torch: the same names, in the
# same order (tests/explain/test_methods.py checks it).
LABELS: dict[Method, str] = {n: s.label for n, s in REGISTRY.items()}


def method_spec(name: str) -> MethodSpec:
    """The registered method called `name`; ChoiceError (a ValueError) naming every method else."""
    return REGISTRY[check_choice(name, METHODS, "saliency method")]


def compute_saliency(
    model: nn.Module, x: torch.Tensor, method: Method = DEFAULT_METHOD, sign: Sign = DEFAULT_SIGN
) -> SaliencyResult:
    """Saliency of network inputs `x` (B, C, H, W) by `method` (one of METHODS): mask (B, 1, H, W).

    Builds the method for this one call; to explain many batches with one model, build
    `REGISTRY[method].cls(model)` once and call its `attribute` per batch.
    """
    return method_spec(method).cls(model).attribute(x, sign)
