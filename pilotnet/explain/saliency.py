"""The comparison methods (input gradient, Grad-CAM, integrated gradients) and their result type.

Every method returns a mask the size of the network input, `(B, 1, H, W)` min-max normalised to
[0, 1] per image, and the model's output for the same batch. `pilotnet.explain.methods` wraps each
of them, and VisualBackProp, as a class built once per model and names them in its registry:

- "visualbackprop": the paper's method (`pilotnet.explain.visualbackprop`), one forward pass, unsigned.
- "gradient": input-gradient saliency (Simonyan et al. 2014), `a = dy/dx` per YUV plane.
- "gradcam": Grad-CAM (Selvaraju et al. 2017) on the last Conv2d + ReLU layer,
  `cam = sum_k alpha_k A_k` with `alpha_k` the spatial mean of `dy/dA_k`, upsampled bilinearly.
- "integrated_gradients": (Sundararajan et al. 2017) `a = (x - b) * mean_alpha dy/dx(b + alpha (x - b))`
  with the midpoint Riemann rule and, by default, the baseline `b` = a black camera frame in YUV
  (Y = 0, U = V = 128): "no image" rather than the odd green that all-zero YUV planes would be.

PilotNet has one scalar regression output (the inverse turning radius), not class scores, so there
is no "evidence for a class": a pixel can push the steering either way, and both matter. The `sign`
argument says which evidence the gradient methods show:

- "abs" (default): `sum_c |a_c|`, how strongly the pixel moves the output in either direction. That
  is what the shift test measures and what VisualBackProp (which is unsigned) shows.
- "positive": `max(sum_c a_c, 0)`, pixels that raise the output (steer towards positive 1/r).
- "negative": `max(-sum_c a_c, 0)`, pixels that lower it; the same as explaining `-y`.

For Grad-CAM the channel sum is the alpha-weighted sum itself, so "abs" is `|cam|`, and the sign is
applied at feature resolution before upsampling. VisualBackProp ignores `sign`. The gradient methods
are computed with `torch.autograd.grad` on a detached copy of the input: the caller's tensors,
parameter `.grad` fields and grad mode are left as they were, and hooks are removed even on errors.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from pilotnet._lazy import lazy_exports
from pilotnet.explain.hooks import layer_outputs
from pilotnet.explain.visualbackprop import conv_relu_layers, normalize_per_image
from pilotnet.options import DEFAULT_METHOD as DEFAULT_METHOD  # re-exported, see below
from pilotnet.options import DEFAULT_SIGN, SIGNS, Method, Sign
from pilotnet.options import METHODS as METHODS

IG_STEPS = 32  # midpoint-rule steps; sum(attr) matches f(x) - f(b) to about 1-2% on PilotNet
IG_CHUNK = 256  # interpolated images per forward/backward pass, bounds memory for big batches

# The registry's names stay importable from here, where they were: METHODS and DEFAULT_METHOD
# (above, from pilotnet.options) and compute_saliency, which lives in pilotnet.explain.methods.
# methods.py imports this module, so that one is looked up on first use, not imported here.
__getattr__, __dir__ = lazy_exports(
    __name__, {"compute_saliency": "pilotnet.explain.methods"}, globals()
)


@dataclass
class SaliencyResult:
    """One method's saliency for a batch: the normalised mask, the model output and the raw map."""

    mask: torch.Tensor  # (B, 1, H, W) in [0, 1] per image, H, W = the network input's size
    output: torch.Tensor  # (B, 1) the model's prediction on the batch
    method: Method
    # (B, 1, h, w) before normalisation: input size for the gradient methods, feature size for
    # Grad-CAM (before upsampling) and VisualBackProp (its lowest intermediate mask, 31x98).
    raw: torch.Tensor


def black_baseline(x: torch.Tensor) -> torch.Tensor:
    """The YUV planes of a black RGB frame, shaped like `x`: Y = 0, U = V = 128 (OpenCV's offset)."""
    b = torch.zeros_like(x)
    if x.shape[1] == 3:
        b[:, 1:] = 128.0
    return b


def apply_sign(signed: torch.Tensor, magnitude: torch.Tensor, sign: Sign) -> torch.Tensor:
    """Pick the evidence to show: |.| summed over planes, or the positive or negative part."""
    if sign == "abs":
        return magnitude
    if sign == "positive":
        return signed.clamp_min(0)
    if sign == "negative":
        return (-signed).clamp_min(0)
    raise ValueError(f"sign must be one of {', '.join(SIGNS)}, not {sign!r}")


def _pixel_map(attr: torch.Tensor, sign: Sign) -> torch.Tensor:
    """(B, C, H, W) per-plane attribution -> (B, 1, H, W) per-pixel map under `sign`."""
    signed = attr.sum(1, keepdim=True)  # (B, 1, H, W)
    magnitude = attr.abs().sum(1, keepdim=True)  # (B, 1, H, W)
    return apply_sign(signed, magnitude, sign)


def input_gradient(model: nn.Module, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """dy/dx for a batch (samples are independent, so the gradient of sum(y) is per-sample)."""
    with torch.enable_grad():
        xi = x.detach().clone().requires_grad_(True)
        y = model(xi)  # (B, 1)
        (grad,) = torch.autograd.grad(y.sum(), xi)
    return grad, y.detach()  # (B, C, H, W), (B, 1)


def gradient_saliency(
    model: nn.Module, x: torch.Tensor, sign: Sign = DEFAULT_SIGN
) -> SaliencyResult:
    """Input-gradient saliency: the per-pixel sensitivity of the steering output."""
    grad, y = input_gradient(model, x)
    raw = _pixel_map(grad, sign)
    return SaliencyResult(normalize_per_image(raw), y, "gradient", raw)


def integrated_gradients(
    model: nn.Module,
    x: torch.Tensor,
    sign: Sign = DEFAULT_SIGN,
    baseline: torch.Tensor | None = None,
    steps: int | None = None,
) -> SaliencyResult:
    """Integrated gradients from `baseline` (default: black frame), midpoint rule, IG_STEPS steps."""
    steps = IG_STEPS if steps is None else steps
    if steps < 1:
        raise ValueError(f"steps must be at least 1, not {steps}")
    b = black_baseline(x) if baseline is None else baseline.to(x).expand_as(x)
    alphas = (torch.arange(steps, dtype=x.dtype, device=x.device) + 0.5) / steps  # (S,)
    batch, rest = x.shape[0], x.shape[1:]
    # (S, B, C, H, W) -> (S*B, C, H, W): every interpolated image, processed in chunks.
    path = (b + alphas.view(-1, 1, 1, 1, 1) * (x - b)).reshape(steps * batch, *rest)
    grads = torch.cat(
        [input_gradient(model, chunk)[0] for chunk in path.split(IG_CHUNK)]
    )  # (S*B, C, H, W)
    mean_grad = grads.view(steps, batch, *rest).mean(0)  # (B, C, H, W)
    attr = (x - b) * mean_grad
    with torch.no_grad():
        y = model(x)
    raw = _pixel_map(attr, sign)
    return SaliencyResult(normalize_per_image(raw), y, "integrated_gradients", raw)


def grad_cam(
    model: nn.Module, x: torch.Tensor, sign: Sign = DEFAULT_SIGN, layer: nn.Module | None = None
) -> SaliencyResult:
    """Grad-CAM on the output of `layer` (default: the last Conv2d's ReLU), upsampled to the input."""
    if layer is None:
        layer = conv_relu_layers(model)[-1][1]
    with torch.enable_grad(), layer_outputs([layer]) as acts:
        xi = x.detach().clone().requires_grad_(True)  # so the graph reaches the layer
        y = model(xi)  # (B, 1)
        if len(acts) != 1:
            raise RuntimeError(f"expected the Grad-CAM layer to run once, it ran {len(acts)}x")
        (grad,) = torch.autograd.grad(y.sum(), acts[0])  # (B, K, h, w)
    act = acts[0].detach()  # (B, K, h, w)
    alpha = grad.mean(dim=(2, 3), keepdim=True)  # (B, K, 1, 1)
    cam = (alpha * act).sum(1, keepdim=True)  # (B, 1, h, w), signed
    raw = apply_sign(cam, cam.abs(), sign)
    up = F.interpolate(raw, size=tuple(x.shape[-2:]), mode="bilinear", align_corners=False)
    return SaliencyResult(normalize_per_image(up), y.detach(), "gradcam", raw)
