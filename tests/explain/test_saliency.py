"""Specification of `pilotnet.explain.saliency`: one mask shape for every method, exact maps on hand-set models."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from pilotnet.explain import saliency
from pilotnet.explain.saliency import (
    METHODS,
    black_baseline,
    compute_saliency,
    grad_cam,
    gradient_saliency,
    integrated_gradients,
)
from pilotnet.explain.visualbackprop import normalize_per_image
from pilotnet.model.network import PilotNet

# Tiny hand-set model: one 1x1 conv (weights W over the three planes), ReLU, and a linear readout
# with weights V over the 2x3 pixels. With every conv output positive it is linear, y = sum_p V_p
# sum_c W_c x_c(p), so every method's map is a number we can write down.
W = torch.tensor([1.0, 2.0, -1.0])
V = torch.tensor([1.0, -2.0, 3.0, 0.5, -1.0, 2.0])


class Tiny(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(nn.Conv2d(3, 1, 1, bias=False), nn.ReLU())
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(6, 1, bias=False))
        with torch.no_grad():
            self.features[0].weight.copy_(W.view(1, 3, 1, 1))
            self.head[1].weight.copy_(V.view(1, 6))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


def tiny_input() -> torch.Tensor:
    """(1, 3, 2, 3) with Y large enough that W . x > 0 at every pixel."""
    y = torch.tensor([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]])
    u = torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    v = torch.tensor([[3.0, 1.0, 4.0], [1.0, 5.0, 9.0]])
    return torch.stack([y, u, v]).unsqueeze(0)


def conv_out(x: torch.Tensor) -> torch.Tensor:
    return (W.view(1, 3, 1, 1) * x).sum(1, keepdim=True)  # (1, 1, 2, 3), all positive here


def vmap() -> torch.Tensor:
    return V.view(1, 1, 2, 3)


def seeded_pilotnet() -> PilotNet:
    torch.manual_seed(0)
    return PilotNet().eval()


def road_batch() -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    return torch.rand(2, 3, 66, 200, generator=g) * 255  # (2, 3, 66, 200) YUV-range values


def test_every_method_gives_a_normalised_mask_of_the_input_size(monkeypatch):
    """All methods: mask (B, 1, 66, 200) spanning exactly [0, 1] per image, output = model(x)."""
    monkeypatch.setattr(saliency, "IG_STEPS", 4)  # the shape does not depend on it; keeps it quick
    model, x = seeded_pilotnet(), road_batch()
    with torch.no_grad():
        expected = model(x)
    for method in METHODS:
        r = compute_saliency(model, x, method)
        assert r.method == method
        assert r.mask.shape == (2, 1, 66, 200), method
        flat = r.mask.flatten(1)
        assert torch.allclose(flat.min(1).values, torch.zeros(2)), method
        assert torch.allclose(flat.max(1).values, torch.ones(2)), method
        torch.testing.assert_close(r.output, expected, rtol=1e-5, atol=1e-6)


def test_visualbackprop_is_the_default_method():
    """compute_saliency without a method is VisualBackProp."""
    model, x = Tiny(), tiny_input()
    assert compute_saliency(model, x).method == "visualbackprop"
    torch.testing.assert_close(compute_saliency(model, x).mask, normalize_per_image(conv_out(x)))


def test_gradient_on_hand_set_model():
    """dy/dx_c(p) = V_p W_c: "abs" sums |.| over planes (4|V_p|), the signed sum is 2 V_p."""
    model, x = Tiny(), tiny_input()
    torch.testing.assert_close(gradient_saliency(model, x, "abs").raw, 4 * vmap().abs())
    torch.testing.assert_close(
        gradient_saliency(model, x, "positive").raw, (2 * vmap()).clamp_min(0)
    )
    torch.testing.assert_close(
        gradient_saliency(model, x, "negative").raw, (-2 * vmap()).clamp_min(0)
    )
    expected_mask = (vmap().abs() - 0.5) / (3 - 0.5)  # |V| spans 0.5..3
    torch.testing.assert_close(gradient_saliency(model, x).mask, expected_mask)


def test_gradcam_on_hand_set_model():
    """alpha = mean(V) = 3.5/6; cam = alpha * conv output; same size as the input, so no resampling."""
    model, x = Tiny(), tiny_input()
    cam = (3.5 / 6) * conv_out(x)
    r = grad_cam(model, x, "abs")
    torch.testing.assert_close(r.raw, cam)
    torch.testing.assert_close(r.mask, normalize_per_image(cam))
    # The evidence is all positive (alpha > 0), so there is nothing that lowers the output.
    assert torch.count_nonzero(grad_cam(model, x, "negative").mask) == 0


def test_integrated_gradients_on_hand_set_model():
    """Along a path from 0 the model stays linear, so IG = x * gradient exactly, summed over planes."""
    model, x = Tiny(), tiny_input()
    r = integrated_gradients(model, x, "abs", baseline=torch.zeros_like(x), steps=4)
    expected = (x * W.view(1, 3, 1, 1) * vmap()).abs().sum(1, keepdim=True)
    torch.testing.assert_close(r.raw, expected)
    signed = integrated_gradients(model, x, "positive", baseline=torch.zeros_like(x), steps=4).raw
    # Completeness: the signed attributions sum to f(x) - f(0).
    pos = signed.sum()
    neg = integrated_gradients(
        model, x, "negative", baseline=torch.zeros_like(x), steps=4
    ).raw.sum()
    torch.testing.assert_close(pos - neg, model(x).sum().detach())


def test_black_baseline_is_a_black_frame_in_yuv():
    """Y = 0 and U = V = 128: OpenCV's YUV of RGB (0, 0, 0)."""
    b = black_baseline(torch.ones(1, 3, 2, 2))
    assert b[:, 0].eq(0).all() and b[:, 1:].eq(128).all()


def test_sign_of_a_scalar_output():
    """'positive' marks pixels that raise the output, 'negative' those that lower it (= explaining -y)."""
    model, x = Tiny(), tiny_input()
    pos = gradient_saliency(model, x, "positive").mask
    neg = gradient_saliency(model, x, "negative").mask
    assert torch.equal(pos > 0, vmap() > 0)
    assert torch.equal(neg > 0, vmap() < 0)
    flipped = Tiny()
    with torch.no_grad():
        flipped.head[1].weight.neg_()
    torch.testing.assert_close(gradient_saliency(flipped, x, "positive").mask, neg)
    torch.testing.assert_close(
        gradient_saliency(flipped, x, "abs").mask, gradient_saliency(model, x, "abs").mask
    )


def test_matches_captum():
    """Gradient, Grad-CAM and integrated gradients equal captum's on PilotNet (same conventions)."""
    captum_attr = pytest.importorskip("captum.attr", reason="captum is an optional extra")
    model, x = seeded_pilotnet(), road_batch().requires_grad_(True)  # captum wants a leaf
    ref = captum_attr.Saliency(model).attribute(x, abs=True).sum(1, keepdim=True)
    torch.testing.assert_close(gradient_saliency(model, x, "abs").raw, ref, rtol=1e-4, atol=1e-9)
    ref = captum_attr.Saliency(model).attribute(x, abs=False).sum(1, keepdim=True).clamp_min(0)
    torch.testing.assert_close(
        gradient_saliency(model, x, "positive").raw, ref, rtol=1e-4, atol=1e-9
    )

    last_relu = model.features[-1]
    cam = captum_attr.LayerGradCam(model, last_relu).attribute(x)  # signed, (2, 1, 1, 18)
    torch.testing.assert_close(grad_cam(model, x, "abs").raw, cam.abs(), rtol=1e-4, atol=1e-9)

    b = black_baseline(x)
    ig = captum_attr.IntegratedGradients(model).attribute(
        x, baselines=b, n_steps=8, method="riemann_middle"
    )
    ours = integrated_gradients(model, x, "abs", steps=8).raw
    torch.testing.assert_close(ours, ig.abs().sum(1, keepdim=True), rtol=1e-4, atol=1e-9)


class Broken(Tiny):
    """Runs the conv layer, then fails in the head: hooks must not survive the error."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.features(x)
        raise RuntimeError("head failed")


def all_hooks(model: nn.Module) -> int:
    return sum(
        len(m._forward_hooks) + len(m._forward_pre_hooks) + len(m._backward_hooks)
        for m in model.modules()
    )


@pytest.mark.parametrize("method", METHODS)
def test_hooks_are_removed_after_errors(method):
    """A forward pass that raises leaves no hook on any module, for every method."""
    model = Broken()
    with pytest.raises(RuntimeError, match="head failed"):
        compute_saliency(model, tiny_input(), method)
    assert all_hooks(model) == 0
    ok = Tiny()
    compute_saliency(ok, tiny_input(), method)
    assert all_hooks(ok) == 0


@pytest.mark.parametrize("method", METHODS)
def test_callers_state_survives(method):
    """Inside no_grad it still works; grad mode, parameter .grad and the input are left as they were."""
    model, x = Tiny(), tiny_input()
    before = x.clone()
    with torch.no_grad():
        r = compute_saliency(model, x, method)
        assert not torch.is_grad_enabled()
    assert r.mask.shape == (1, 1, 2, 3)
    assert all(p.grad is None for p in model.parameters())
    assert not x.requires_grad and torch.equal(x, before)
    assert not r.mask.requires_grad


def test_bad_arguments():
    """An unknown method names the choices; an unknown sign is refused."""
    with pytest.raises(ValueError, match="visualbackprop, gradient"):
        compute_saliency(Tiny(), tiny_input(), "lrp")
    with pytest.raises(ValueError, match="sign"):
        compute_saliency(Tiny(), tiny_input(), "gradient", sign="both")
