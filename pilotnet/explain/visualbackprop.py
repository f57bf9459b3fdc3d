"""VisualBackProp (Bojarski et al. 2016, arXiv 1611.05418): which input pixels the conv features see.

For each conv layer (after its ReLU) the feature maps are averaged over channels. Starting at the
top, the averaged map is scaled up to the size of the layer below by a deconvolution with that
layer's kernel size and stride, weights 1 and bias 0, and multiplied with the averaged map there:
an intermediate mask. Repeated down to the input, the last mask is min-max normalised to [0, 1].

A deconvolution with all-ones weights and a single channel is separable: along each axis, output
position o receives input i when i*s - p <= o < i*s - p + k. So `up(X) = A_h @ X @ A_w^T` with two
small 0/1 matrices, built once per model and input size. That is exact (the test compares it with a
brute-force scatter loop) and costs two tiny matmuls instead of a ConvTranspose2d launch per level.

At batch 1 the arithmetic is negligible and the cost is the number of tensor operations, each some
microseconds, so the code keeps that number down: PilotNet hands over its feature maps without
forward hooks, the per-model plan is checked cheaply, and min-max uses amin/amax rather than the
slower aminmax(dim). `benchmarks/bench_saliency.py` measures the result against the forward pass.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import lru_cache

import torch
from torch import nn

from pilotnet.explain.hooks import layer_outputs
from pilotnet.model.network import PilotNet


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


# Activations whose output VisualBackProp reads. LeakyReLU and ELU let negative values through;
# a negative activation means the unit is off, and the averaged maps are multiplied level by level,
# where two negatives would make a positive: so only the positive part is averaged (for ReLU that
# changes nothing).
ACTIVATIONS = (nn.ReLU, nn.LeakyReLU, nn.ELU, nn.SELU, nn.SiLU, nn.Tanh, nn.Sigmoid, nn.Softplus)
_POOLS = (nn.MaxPool2d, nn.AvgPool2d)
_BETWEEN = (nn.BatchNorm2d, nn.Dropout, nn.Dropout2d, nn.Identity)  # inside a level, no scaling


@dataclass(frozen=True)
class FeatureLevel:
    """One scaling step of the feature chain: a conv (read after its activation) or a pooling."""

    kind: str  # "conv" or "pool"
    module: nn.Module  # the Conv2d or the pooling layer: kernel, stride, padding
    tap: nn.Module  # whose output is averaged: the conv's activation, or the pooling itself
    level: _Level


def _pair(v: int | tuple[int, ...]) -> tuple[int, int]:
    return (v, v) if isinstance(v, int) else (int(v[0]), int(v[1]))


def _level_of(
    m: nn.Conv2d | nn.MaxPool2d | nn.AvgPool2d, pre_pad: tuple[int, int] = (0, 0)
) -> _Level:
    k = _pair(m.kernel_size)  # ints or int tuples for these layers
    s = _pair(m.stride or m.kernel_size)
    p = _pair(m.padding)  # type: ignore[arg-type]  # a str padding is refused by feature_levels
    return _Level(k, s, (p[0] + pre_pad[0], p[1] + pre_pad[1]))


def feature_levels(model: nn.Module) -> list[FeatureLevel]:
    """The conv and pooling steps of the model's feature chain, in registration (forward) order.

    Each Conv2d must reach an activation (`ACTIVATIONS`), with at most a BatchNorm or a dropout
    between them; a ZeroPad2d before a conv counts as its padding (its leading side); pooling after
    the first conv is a scaling step of its own. The walk ends at the first Flatten or Linear.
    Raises ValueError for a chain it cannot read.
    """
    levels: list[FeatureLevel] = []
    conv: nn.Conv2d | None = None
    pre_pad = (0, 0)
    for m in (m for m in model.modules() if not list(m.children())):  # leaves in order
        if isinstance(m, (nn.Flatten, nn.Linear)) or type(m).__name__.startswith("Flatten"):
            break
        if isinstance(m, nn.ZeroPad2d):
            left, _right, top, _bottom = m.padding
            pre_pad = (top, left)
        elif isinstance(m, nn.Conv2d):
            if conv is not None:
                raise ValueError(
                    f"VisualBackProp needs a ReLU (or another activation) after every Conv2d; {conv} has {m}"
                )
            if m.dilation != (1, 1) or m.groups != 1 or isinstance(m.padding, str):
                raise ValueError(f"VisualBackProp supports plain conv layers only, not {m}")
            conv = m
        elif isinstance(m, ACTIVATIONS) and conv is not None:
            levels.append(FeatureLevel("conv", conv, m, _level_of(conv, pre_pad)))
            conv, pre_pad = None, (0, 0)
        elif isinstance(m, _POOLS) and conv is None and levels:
            levels.append(FeatureLevel("pool", m, m, _level_of(m)))
        elif not isinstance(m, _BETWEEN) and conv is not None:
            raise ValueError(
                f"VisualBackProp needs a ReLU (or another activation) after every Conv2d; {conv} has {m}"
            )
    if conv is not None:
        raise ValueError(
            f"VisualBackProp needs a ReLU (or another activation) after every Conv2d; {conv} has none"
        )
    if not any(lv.kind == "conv" for lv in levels):
        raise ValueError("the model has no Conv2d + ReLU layers to visualise")
    return levels


def conv_relu_layers(model: nn.Module) -> list[tuple[nn.Conv2d, nn.Module]]:
    """The (Conv2d, activation) pairs of the model's feature chain, in forward order.

    PilotNet's are (Conv2d, ReLU); imported chains may have BatchNorm between and LeakyReLU or ELU
    (see `feature_levels`). Raises ValueError for a chain VisualBackProp cannot read.
    """
    return [(lv.module, lv.tap) for lv in feature_levels(model) if lv.kind == "conv"]  # type: ignore[misc]


@lru_cache(maxsize=256)
def _ones_deconv_matrix(
    n_in: int, n_out: int, k: int, s: int, p: int, device: torch.device, dtype: torch.dtype
) -> torch.Tensor:
    """(n_out, n_in) 0/1 matrix of a 1-D ones-weight transposed conv cropped/padded to n_out."""
    o = torch.arange(n_out).unsqueeze(1)  # (n_out, 1)
    i = torch.arange(n_in).unsqueeze(0)  # (1, n_in)
    start = i * s - p
    return ((o >= start) & (o < start + k)).to(device, dtype).contiguous()


def _deconv_matrices(
    level: _Level, size_in: tuple[int, int], size: tuple[int, int], device, dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """(A_h, A_w^T) of up(X) = A_h @ X @ A_w^T from size_in onto size."""
    a_h = _ones_deconv_matrix(
        size_in[0], size[0], level.kernel[0], level.stride[0], level.padding[0], device, dtype
    )
    a_w = _ones_deconv_matrix(
        size_in[1], size[1], level.kernel[1], level.stride[1], level.padding[1], device, dtype
    )
    return a_h, a_w.T.contiguous()


def _apply(a_h: torch.Tensor, a_wt: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """A_h @ X @ A_w^T for each map of (B, 1, h, w) -> (B, 1, H, W)."""
    b, _, h, w = x.shape
    out_h, out_w = a_h.shape[0], a_wt.shape[1]
    if b == 1:  # two plain GEMMs: half the per-call cost of the broadcast batched path
        # Columns first: (h, w) @ (w, W) then (H, h) @ (h, W) takes a third or more fewer
        # multiply-adds than rows first at every PilotNet level (1.0 M, not 1.5 M, at the input).
        return (a_h @ (x.view(h, w) @ a_wt)).view(1, 1, out_h, out_w)
    cols = x.view(b, h, w) @ a_wt  # (B, h, W): one (B*h, w) @ (w, W) GEMM
    return torch.matmul(a_h, cols).view(b, 1, out_h, out_w)  # (B, 1, H, W)


def upsample_ones(x: torch.Tensor, level: _Level, size: tuple[int, int]) -> torch.Tensor:
    """Ones-weight, zero-bias deconvolution of (B, 1, h, w) onto `size` (the layer below's h, w).

    Equal to ConvTranspose2d(1, 1, k, s, padding=p, output_padding=size - ((h-1)*s - 2p + k)) with
    weights 1, for any output padding, including the ones that public ports get wrong.
    """
    a_h, a_wt = _deconv_matrices(level, (x.shape[-2], x.shape[-1]), size, x.device, x.dtype)
    return _apply(a_h, a_wt, x)


def normalize_per_image(x: torch.Tensor) -> torch.Tensor:
    """Min-max normalise each image of (B, 1, H, W) to [0, 1]; a constant image becomes all zeros."""
    flat = x.flatten(1)
    # amin and amax apart are faster than aminmax(dim=1) on CPU (benchmarks/bench_saliency.py).
    lo, hi = flat.amin(1).view(-1, 1, 1, 1), flat.amax(1).view(-1, 1, 1, 1)
    # A dead network gives span 0; the smallest normal float keeps the mask 0 there, not NaN.
    return (x - lo).div_((hi - lo).clamp_min_(torch.finfo(x.dtype).tiny))


class ModelPlan:
    """What VisualBackProp needs to know about one model, worked out once (see `model_plan`)."""

    def __init__(self, model: nn.Module):
        # PilotNet hands its feature maps over directly; any other chain goes through hooks.
        self.direct = isinstance(model, PilotNet) and type(model).forward is PilotNet.forward
        self.key = self.key_of(model)
        self.steps = feature_levels(model)
        self.pairs = [(s.module, s.tap) for s in self.steps]
        self.levels = [s.level for s in self.steps]
        # Read only the positive part where an activation lets negatives through (see ACTIVATIONS).
        self.keep = (
            _channel_mean
            if all(isinstance(s.tap, (nn.ReLU, *_POOLS)) for s in self.steps)
            else _positive_channel_mean
        )
        self.matrices: dict[tuple, list[tuple[torch.Tensor, torch.Tensor]]] = {}

    def key_of(self, model: nn.Module) -> tuple[int, ...]:
        """The identities of the layers the plan was derived from; a swapped layer changes it.

        Walking all of a model's modules is a sizeable share of VisualBackProp's own work at
        batch 1, so for PilotNet only its feature chain is checked.
        """
        if self.direct:
            assert isinstance(model, PilotNet)
            return (id(model.features), *map(id, model.features))
        return tuple(map(id, model.modules()))

    def deconv_matrices(
        self, averaged: list[torch.Tensor], images: torch.Tensor
    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(A_h, A_w^T) of up_j for every level j, built once per input size, device and dtype."""
        dtype = averaged[0].dtype
        key = (images.shape[-2], images.shape[-1], images.device, dtype)
        mats = self.matrices.get(key)
        if mats is None:
            sizes = [(a.shape[-2], a.shape[-1]) for a in averaged]
            below = [(images.shape[-2], images.shape[-1])] + sizes[:-1]  # up_j lands on these
            mats = [
                _deconv_matrices(lv, sizes[j], below[j], images.device, dtype)
                for j, lv in enumerate(self.levels)
            ]
            self.matrices[key] = mats
        return mats


_PLANS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def model_plan(model: nn.Module, plan: ModelPlan | None = None) -> ModelPlan:
    """The model's plan: `plan` while it still fits the model, else the one cached per model,
    rebuilt when one of its layers was replaced."""
    if plan is not None and plan.key == plan.key_of(model):
        return plan
    plan = _PLANS.get(model)
    if plan is None or plan.key != plan.key_of(model):
        plan = _PLANS[model] = ModelPlan(model)
    return plan


def _has_own_hooks(model: nn.Module) -> bool:
    """Whether calling `model` itself would run hooks that the direct path would skip."""
    g = nn.modules.module
    return bool(
        model._forward_hooks
        or model._forward_pre_hooks
        or g._global_forward_hooks
        or g._global_forward_pre_hooks
    )


def _channel_mean(x: torch.Tensor) -> torch.Tensor:
    return x.mean(1, keepdim=True)  # (B, C, h, w) -> (B, 1, h, w)


def _positive_channel_mean(x: torch.Tensor) -> torch.Tensor:
    return x.clamp(min=0).mean(1, keepdim=True)  # LeakyReLU / ELU: negative means off


def _averaged_maps(
    model: nn.Module, plan: ModelPlan, images: torch.Tensor
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The model's output and each conv layer's channel-mean map after ReLU, in one forward pass."""
    if plan.direct and not _has_own_hooks(model):
        return model.forward_with_features(images, keep=_channel_mean)  # type: ignore[operator]
    with layer_outputs([tap for _module, tap in plan.pairs], plan.keep) as averaged:
        output = model(images)  # (B, 1)
    return output, averaged


def visual_backprop(model: nn.Module, images: torch.Tensor) -> VisualBackPropResult:
    """VisualBackProp masks for a batch of network inputs (B, C, H, W), with the model's output.

    One forward pass, no gradients. For PilotNet the feature maps come straight from
    `PilotNet.forward_with_features`; for any other Conv2d + ReLU chain, hooks on the ReLUs collect
    them and are removed before returning, also when the forward pass raises. The per-model plan
    is cached; `pilotnet.explain.methods.VisualBackProp` holds it instead, for calls per batch.
    """
    return visual_backprop_with_plan(model, model_plan(model), images)


@torch.no_grad()
def visual_backprop_with_plan(
    model: nn.Module, plan: ModelPlan, images: torch.Tensor
) -> VisualBackPropResult:
    """`visual_backprop` with the model's plan (`model_plan(model)`) given."""
    output, averaged = _averaged_maps(model, plan, images)
    if len(averaged) != len(plan.pairs):
        raise RuntimeError(
            f"expected {len(plan.pairs)} feature maps, the forward pass gave {len(averaged)}"
        )
    mats = plan.deconv_matrices(averaged, images)

    n = len(averaged)
    intermediate: list[torch.Tensor] = [averaged[-1]] * n  # (B, 1, 1, 18) at the top
    for i in range(n - 2, -1, -1):
        # Out of place, so `averaged` stays the averaged maps.
        intermediate[i] = averaged[i] * _apply(*mats[i + 1], intermediate[i + 1])
    full = _apply(*mats[0], intermediate[0])  # (B, 1, 66, 200)
    return VisualBackPropResult(averaged, intermediate, normalize_per_image(full), output)


def level_names(model: nn.Module) -> tuple[str, ...]:
    """Names of the model's VisualBackProp levels, lowest first ("conv1", "conv2", "pool1", ...)."""
    counts = {"conv": 0, "pool": 0}
    names = []
    for level in feature_levels(model):
        counts[level.kind] += 1
        names.append(f"{level.kind}{counts[level.kind]}")
    return tuple(names)
