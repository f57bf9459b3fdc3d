"""Signed evidence: left and right pushes of a gradient method on one scale, drawn in two colours."""

import numpy as np
import pytest
import torch

from pilotnet.explain.signed import LEFT_RGB, RIGHT_RGB, signed_evidence, signed_overlay


class TwoSided(torch.nn.Module):
    """1/r = 2 * (Y of the left patch) - 1 * (Y of the right patch): known signed gradients."""

    def __init__(self) -> None:
        super().__init__()
        w = torch.zeros(12, 20)
        w[4:8, 2:6] = 2.0  # brighter here steers left
        w[4:8, 14:18] = -1.0  # brighter here steers right, half as strongly
        self.w = torch.nn.Parameter(w)
        self.features = torch.nn.Sequential(torch.nn.Conv2d(3, 1, 1), torch.nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.features(x)  # present for Grad-CAM's layer lookup; not used by the output
        return (x[:, 0] * self.w).sum((1, 2)).unsqueeze(1)


def test_left_and_right_evidence_of_the_input_gradient_on_one_scale():
    ev = signed_evidence(TwoSided(), torch.rand(1, 3, 12, 20) * 255, "gradient")
    assert ev.left[0, 4:8, 2:6] == pytest.approx(1.0)
    assert ev.right[0, 4:8, 14:18] == pytest.approx(0.5)  # half the push, half the colour
    assert ev.left[0, :, 10:].max() == 0.0 and ev.right[0, :, :10].max() == 0.0


def test_visualbackprop_has_no_sign():
    with pytest.raises(ValueError, match="no sign"):
        signed_evidence(TwoSided(), torch.rand(1, 3, 12, 20), "visualbackprop")


def test_the_overlay_draws_left_blue_and_right_orange():
    rgb = np.full((2, 3, 3), 100, np.uint8)
    left = np.array([[1.0, 0, 0], [0, 0, 0]])
    right = np.array([[0, 0, 1.0], [0, 0, 0]])
    out = signed_overlay(rgb, left, right, strength=1.0)
    assert out[0, 0].tolist() == LEFT_RGB.astype(int).tolist()
    assert out[0, 2].tolist() == RIGHT_RGB.astype(int).tolist()
    assert out[1].tolist() == rgb[1].tolist()
    with pytest.raises(ValueError, match="differ in size"):
        signed_overlay(rgb, left[:, :2], right)
