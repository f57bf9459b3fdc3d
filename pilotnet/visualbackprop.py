"""VisualBackProp (Bojarski et al. 2016, arXiv 1611.05418): which input pixels the conv features see.

For each conv layer (after its ReLU) the feature maps are averaged over channels. Starting at the
top, the averaged map is scaled up to the size of the layer below by a deconvolution with that
layer's kernel size and stride, weights 1 and bias 0, and multiplied with the averaged map there:
an intermediate mask. Repeated down to the input, the last mask is min-max normalised to [0, 1].

A deconvolution with all-ones weights and a single channel is separable: along each axis, output
position o receives input i when i*s - p <= o < i*s - p + k. So `up(X) = A_h @ X @ A_w^T` with two
small 0/1 matrices, cached per shape. That is exact (the test compares it with a brute-force scatter
loop) and costs two tiny batched matmuls instead of a ConvTranspose2d launch per level, which is
what keeps VisualBackProp under a few percent of the forward pass.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass
from functools import lru_cache

import torch
from torch import nn


@dataclass
class VisualBackPropResult:
    """Everything VisualBackProp computes for a batch; lists are ordered lowest conv layer first."""

    averaged: list[torch.Tensor]  # 5 x (B, 1, h, w): channel mean after ReLU, 31x98 ... 1x18
    intermediate: list[torch.Tensor]  # 5 x (B, 1, h, w): averaged[i] * up(intermediate[i+1])
    mask: torch.Tensor  # (B, 1, 66, 200) in [0, 1] per image
    output: torch.Tensor  # (B, 1) the model's prediction for the same forward pass


@dataclass(frozen=True)
class _Level:
    kernel: tuple[int, int]
    stride: tuple[int, int]
    padding: tuple[int, int]


def conv_relu_layers(model: nn.Module) -> list[tuple[nn.Conv2d, nn.Module]]:
    """The (Conv2d, ReLU) pairs of the model's feature chain, in forward order.

    Accepts any module whose Conv2d layers are each directly followed by a ReLU in registration
    order (PilotNet's `features`, or a user's own chain); raises ValueError otherwise.
    """
    mods = [m for m in model.modules() if not list(m.children())]  # leaves in registration order
    pairs = []
    for i, m in enumerate(mods):
        if isinstance(m, nn.Conv2d):
            nxt = mods[i + 1] if i + 1 < len(mods) else None
            if not isinstance(nxt, nn.ReLU):
                raise ValueError(f"VisualBackProp needs a ReLU after every Conv2d; {m} has {nxt}")
            if m.dilation != (1, 1) or m.groups != 1 or isinstance(m.padding, str):
                raise ValueError(f"VisualBackProp supports plain conv layers only, not {m}")
            pairs.append((m, nxt))
    if not pairs:
        raise ValueError("the model has no Conv2d + ReLU layers to visualise")
    return pairs


@lru_cache(maxsize=256)
def _ones_deconv_matrix(
    n_in: int, n_out: int, k: int, s: int, p: int, device: torch.device, dtype: torch.dtype
) -> torch.Tensor:
    """(n_out, n_in) 0/1 matrix of a 1-D ones-weight transposed conv cropped/padded to n_out."""
    o = torch.arange(n_out).unsqueeze(1)  # (n_out, 1)
    i = torch.arange(n_in).unsqueeze(0)  # (1, n_in)
    start = i * s - p
    return ((o >= start) & (o < start + k)).to(device, dtype).contiguous()


def upsample_ones(x: torch.Tensor, level: _Level, size: tuple[int, int]) -> torch.Tensor:
    """Ones-weight, zero-bias deconvolution of (B, 1, h, w) onto `size` (the layer below's h, w).

    Equal to ConvTranspose2d(1, 1, k, s, padding=p, output_padding=size - ((h-1)*s - 2p + k)) with
    weights 1, for any output padding, including the ones that public ports get wrong.
    """
    b, _, h, w = x.shape
    a_h = _ones_deconv_matrix(
        h, size[0], level.kernel[0], level.stride[0], level.padding[0], x.device, x.dtype
    )
    a_wt = _ones_deconv_matrix(
        w, size[1], level.kernel[1], level.stride[1], level.padding[1], x.device, x.dtype
    ).T
    # Columns first as one (B*h, w) @ (w, W) GEMM, then rows batched: A_h @ X @ A_w^T.
    cols = (x.reshape(b * h, w) @ a_wt).view(b, h, size[1])  # (B, h, W)
    return torch.matmul(a_h, cols).view(b, 1, size[0], size[1])  # (B, 1, H, W)


def normalize_per_image(x: torch.Tensor) -> torch.Tensor:
    """Min-max normalise each image of (B, 1, H, W) to [0, 1]; a constant image becomes all zeros."""
    lo, hi = torch.aminmax(x.flatten(1), dim=1)
    lo, span = lo.view(-1, 1, 1, 1), (hi - lo).view(-1, 1, 1, 1)
    # A dead network gives span 0: divide by 1 there so the mask is 0, not NaN.
    return (x - lo) / torch.where(span > 0, span, torch.ones_like(span))


_LEVELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _levels(model: nn.Module) -> tuple[list[tuple[nn.Conv2d, nn.Module]], list[_Level]]:
    """The conv/ReLU pairs and their deconvolution parameters, cached per model.

    The cache key is the identity of every submodule, so replacing a layer invalidates it; the
    walk costs ~15 us against ~60 us for re-deriving the pairs, which matters at batch 1.
    """
    key = tuple(map(id, model.modules()))
    cached = _LEVELS.get(model)
    if cached is None or cached[0] != key:
        pairs = conv_relu_layers(model)
        levels = [_Level(c.kernel_size, c.stride, c.padding) for c, _ in pairs]  # type: ignore[arg-type]
        cached = _LEVELS[model] = (key, pairs, levels)
    return cached[1], cached[2]


@torch.no_grad()
def visual_backprop(model: nn.Module, images: torch.Tensor) -> VisualBackPropResult:
    """VisualBackProp masks for a batch of network inputs (B, C, H, W), with the model's output.

    One forward pass, no gradients. Hooks on the ReLUs collect the feature maps and are removed
    before returning, also when the forward pass raises.
    """
    pairs, levels = _levels(model)
    averaged: list[torch.Tensor] = []
    caller = threading.get_ident()

    def keep_mean(_module: nn.Module, _inputs: tuple, out: torch.Tensor) -> None:
        # Hooks fire for every thread's forward pass; keep only this call's, so two threads
        # explaining one shared model (the explorer's tabs) never mix their maps.
        if threading.get_ident() == caller:
            averaged.append(out.mean(1, keepdim=True))  # (B, 1, h, w)

    hooks = [relu.register_forward_hook(keep_mean) for _conv, relu in pairs]
    try:
        output = model(images)  # (B, 1)
    finally:
        for h in hooks:
            h.remove()
    if len(averaged) != len(pairs):
        raise RuntimeError(
            f"expected {len(pairs)} feature maps, the forward pass gave {len(averaged)}"
        )

    n = len(averaged)
    intermediate: list[torch.Tensor] = [averaged[-1]] * n  # (B, 1, 1, 18) at the top
    for i in range(n - 2, -1, -1):
        up = upsample_ones(intermediate[i + 1], levels[i + 1], tuple(averaged[i].shape[-2:]))
        intermediate[i] = averaged[i] * up  # out of place: `averaged` stays the averaged maps
    full = upsample_ones(intermediate[0], levels[0], tuple(images.shape[-2:]))  # (B, 1, 66, 200)
    return VisualBackPropResult(averaged, intermediate, normalize_per_image(full), output)
