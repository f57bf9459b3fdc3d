"""Sanity checks for saliency masks (Adebayo et al. 2018): do they change when the model does?

*Cascading model-parameter randomisation*: re-initialise the model's layers one at a time, from
the output layer down to the first convolution, keeping the earlier randomisations, and compute
the mask of the same input after each step. A mask that explains the trained model must change
as its weights are destroyed; one that stays the same shows the input's edges, not the model. The
change is measured by the Spearman rank correlation and the SSIM between the original and each
randomised mask (1 = unchanged).

VisualBackProp reads only the convolutional feature maps, so randomising the fully connected
layers cannot change its mask: the check reports those layers as ones the method does not see,
which is what the method is, not a failure. What matters for it is the correlation once the conv
layers are randomised.

Layers are re-initialised with their own `reset_parameters()` (PyTorch's default initialisation
for that layer type) under a seeded generator, on a deep copy: the caller's model is not touched.

*Data randomisation* (the paper's second test): the same architecture trained on the same frames
with their labels shuffled (`pilotnet train --shuffle-labels`) has learned nothing about
steering; a mask that explains the real model should differ from that model's mask of the same
frame. `data_randomisation` gives, per method and frame, the rank correlation and SSIM between the
two (high: the method shows the input, not what was learned).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

from pilotnet.explain.saliency import compute_saliency

UNCHANGED = 0.99  # rank correlation above which a randomisation step counts as "mask unchanged"


@dataclass(frozen=True)
class RandomisationResult:
    """One method's masks as the layers are randomised from the top down (cumulatively)."""

    method: str
    layers: list[str]  # layer randomised at each step, output layer first
    kinds: list[str]  # "conv", "linear" or another module class name, per step
    original: np.ndarray  # (H, W) mask of the trained model
    masks: np.ndarray  # (L, H, W) mask after each step
    rank_correlation: np.ndarray  # (L,) Spearman correlation with the original
    ssim: np.ndarray  # (L,) SSIM with the original

    @property
    def unchanged_layers(self) -> list[str]:
        """Steps after which the mask stayed (almost) the same: weights the method does not see."""
        return [
            n for n, r in zip(self.layers, self.rank_correlation, strict=True) if r >= UNCHANGED
        ]

    @property
    def after_all_conv(self) -> float:
        """Rank correlation once every conv layer is randomised (the last step): NaN if none."""
        conv = [i for i, k in enumerate(self.kinds) if k == "conv"]
        return float(self.rank_correlation[max(conv)]) if conv else float("nan")

    @property
    def flagged(self) -> bool:
        """The mask hardly changes even with every layer randomised: it does not explain the model."""
        return bool(self.rank_correlation[-1] >= UNCHANGED)


def rank_data(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n of the flattened values, ties given the mean of the ranks they span."""
    flat = np.asarray(x, np.float64).ravel()
    order = np.argsort(flat, kind="stable")
    sorted_vals = flat[order]
    starts = np.r_[True, sorted_vals[1:] != sorted_vals[:-1]]
    group = np.cumsum(starts) - 1  # group id of each sorted value
    first = np.flatnonzero(starts)
    counts = np.diff(np.r_[first, flat.size])
    mean_rank = first + (counts + 1) / 2.0  # 1-based mean rank of each tie group
    ranks = np.empty(flat.size)
    ranks[order] = mean_rank[group]
    return ranks


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation of two arrays of one size (NaN if either is constant)."""
    ra, rb = rank_data(a), rank_data(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denom = float(np.sqrt((ra * ra).sum() * (rb * rb).sum()))
    return float((ra * rb).sum() / denom) if denom > 0 else float("nan")


def ssim(a: np.ndarray, b: np.ndarray, data_range: float = 1.0) -> float:
    """Mean structural similarity (Wang et al. 2004): 11x11 Gaussian window, sigma 1.5."""
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise ValueError(f"SSIM needs two 2-D arrays of one shape, not {x.shape} and {y.shape}")
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2

    def blur(z: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(z, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)

    mx, my = blur(x), blur(y)
    vx, vy, cxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return float(s.mean())


def parameter_layers(model: nn.Module) -> list[tuple[str, nn.Module]]:
    """Modules with their own parameters and `reset_parameters`, in registration (forward) order."""
    return [
        (name, m)
        for name, m in model.named_modules()
        if any(True for _ in m.parameters(recurse=False)) and hasattr(m, "reset_parameters")
    ]


def _kind(m: nn.Module) -> str:
    if isinstance(m, nn.Conv2d):
        return "conv"
    if isinstance(m, nn.Linear):
        return "linear"
    return type(m).__name__


def _mask(model: nn.Module, x: torch.Tensor, method: str) -> np.ndarray:
    """The masks of one batch `x`: (B, H, W)."""
    return compute_saliency(model, x, method).mask[:, 0].detach().cpu().numpy()


def masks_of(model: nn.Module, x: torch.Tensor, method: str, batch_size: int = 16) -> np.ndarray:
    """(B, H, W) masks of the inputs `x` (B, C, H, W), in batches of `batch_size`."""
    parts = []
    for i in range(0, len(x), batch_size):
        chunk = x[i : i + batch_size]
        m = np.asarray(_mask(model, chunk, method))
        parts.append(m.reshape(len(chunk), *m.shape[-2:]))
    return np.concatenate(parts) if parts else np.zeros((0, *x.shape[-2:]))


def cascading_randomisation_batch(
    model: nn.Module, x: torch.Tensor, method: str, seed: int = 0
) -> list[RandomisationResult]:
    """`cascading_randomisation` of every input of `x` (B, C, H, W), one randomised copy for all:
    each step's masks are computed in one batch."""
    work = copy.deepcopy(model).eval()
    original = masks_of(work, x, method)  # (B, H, W)
    layers = parameter_layers(work)[::-1]
    steps = []
    for i, (_, module) in enumerate(layers):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + i)
            module.reset_parameters()  # type: ignore[operator]
        steps.append(masks_of(work, x, method))
    # (L, B, H, W): the masks after each step
    stack = np.stack(steps) if steps else np.zeros((0, *original.shape))
    names, kinds = [n for n, _ in layers], [_kind(m) for _, m in layers]
    return [
        RandomisationResult(
            method=method,
            layers=names,
            kinds=kinds,
            original=original[b],
            masks=stack[:, b],
            rank_correlation=np.array([spearman(original[b], m) for m in stack[:, b]]),
            ssim=np.array([ssim(original[b], m) for m in stack[:, b]]),
        )
        for b in range(len(original))
    ]


def cascading_randomisation(
    model: nn.Module, x: torch.Tensor, method: str, seed: int = 0
) -> RandomisationResult:
    """Masks of one input `x` (1, C, H, W) as `model`'s layers are randomised from the top down."""
    if x.ndim != 4 or x.shape[0] != 1:
        raise ValueError(f"x must be one network input (1, C, H, W), not {tuple(x.shape)}")
    return cascading_randomisation_batch(model, x, method, seed)[0]


@dataclass(frozen=True)
class DataRandomisationResult:
    """One method's masks of the same frames under the real model and the shuffled-label model."""

    method: str
    rank_correlation: np.ndarray  # (B,) Spearman correlation of the two masks of each frame
    ssim: np.ndarray  # (B,) SSIM of the two masks of each frame
    original: np.ndarray  # (B, H, W) masks of the real model
    shuffled: np.ndarray  # (B, H, W) masks of the model trained on shuffled labels

    @property
    def flagged(self) -> bool:
        """The masks hardly differ (median correlation >= UNCHANGED): they do not show what the
        model learned from its labels."""
        r = self.rank_correlation[np.isfinite(self.rank_correlation)]
        return bool(r.size and np.median(r) >= UNCHANGED)


def data_randomisation(
    model: nn.Module,
    shuffled_model: nn.Module,
    x: torch.Tensor,
    methods: list[str],
    batch_size: int = 16,
) -> dict[str, DataRandomisationResult]:
    """Per method, how alike the masks of `model` and of `shuffled_model` (the same architecture
    trained on shuffled labels) are on the inputs `x` (B, C, H, W)."""
    out = {}
    for method in methods:
        a = masks_of(model, x, method, batch_size)
        b = masks_of(shuffled_model, x, method, batch_size)
        out[method] = DataRandomisationResult(
            method=method,
            rank_correlation=np.array([spearman(p, q) for p, q in zip(a, b, strict=True)]),
            ssim=np.array([ssim(p, q) for p, q in zip(a, b, strict=True)]),
            original=a,
            shuffled=b,
        )
    return out
