"""Cascading parameter randomisation, with its rank correlation and SSIM checked by hand."""

import math

import cv2
import numpy as np
import pytest
import torch

from pilotnet import PilotNet, PilotNetConfig
from pilotnet.explain.sanity import (
    cascading_randomisation,
    parameter_layers,
    rank_data,
    spearman,
    ssim,
)


def test_rank_data_gives_tied_values_their_mean_rank():
    assert rank_data(np.array([10, 20, 20, 5])).tolist() == [2.0, 3.5, 3.5, 1.0]
    assert rank_data(np.array([[3.0, 3.0], [3.0, 1.0]])).tolist() == [3.0, 3.0, 3.0, 1.0]


def test_spearman_against_the_textbook_formula_without_ties():
    rng = np.random.default_rng(0)
    a, b = rng.random(50), rng.random(50)
    d = rank_data(a) - rank_data(b)
    n = a.size
    assert spearman(a, b) == pytest.approx(1 - 6 * (d * d).sum() / (n * (n * n - 1)))
    assert spearman(a, np.exp(a)) == pytest.approx(1.0)  # any increasing map: 1
    assert spearman(a, -a) == pytest.approx(-1.0)
    assert math.isnan(spearman(a, np.ones(50)))


def brute_ssim(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM with an explicit loop over windows: the same window, padding and constants."""
    g = cv2.getGaussianKernel(11, 1.5)
    w = g @ g.T
    pa, pb = np.pad(a, 5, mode="symmetric"), np.pad(b, 5, mode="symmetric")
    c1, c2 = 0.01**2, 0.03**2
    vals = []
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            x, y = pa[i : i + 11, j : j + 11], pb[i : i + 11, j : j + 11]
            mx, my = (w * x).sum(), (w * y).sum()
            vx, vy = (w * x * x).sum() - mx * mx, (w * y * y).sum() - my * my
            cxy = (w * x * y).sum() - mx * my
            num = (2 * mx * my + c1) * (2 * cxy + c2)
            vals.append(num / ((mx * mx + my * my + c1) * (vx + vy + c2)))
    return float(np.mean(vals))


def test_ssim_equals_a_loop_over_windows_and_is_one_for_equal_masks():
    rng = np.random.default_rng(1)
    a = rng.random((14, 18))
    b = np.clip(a + 0.2 * rng.standard_normal(a.shape), 0, 1)
    assert ssim(a, b) == pytest.approx(brute_ssim(a, b), rel=1e-9)
    assert ssim(a, a) == pytest.approx(1.0)
    assert ssim(a, b) < 0.9
    with pytest.raises(ValueError, match="one shape"):
        ssim(a, a[:, :-1])


def small_model() -> PilotNet:
    torch.manual_seed(0)
    return PilotNet(PilotNetConfig()).eval()


def test_layers_are_randomised_from_the_output_down_on_a_copy():
    model = small_model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    x = torch.rand(1, 3, 66, 200) * 255
    r = cascading_randomisation(model, x, "gradient")
    names = [n for n, _ in parameter_layers(model)]
    assert r.layers == names[::-1]  # output layer first
    assert r.kinds[0] == "linear" and r.kinds[-1] == "conv"
    assert r.masks.shape == (len(names), 66, 200)
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), f"{k} changed in the caller's model"
    assert r.rank_correlation[-1] < 0.9  # the input gradient of a random network differs
    assert not r.flagged


def test_visualbackprop_does_not_see_the_fully_connected_layers_but_sees_the_convs():
    """Its mask is made of conv feature maps: FC randomisation leaves it exactly unchanged.

    On the shipped model and a road frame, randomising the convs takes the mask far from the
    original (a random network's mask is no longer the trained one's lane markings).
    """
    from pilotnet import load_model, open_recording, to_network_input

    model = load_model()
    rec = open_recording("recordings/roadworld/marked-lanes-cars-crosswalk.mcap")
    x = to_network_input([rec.image(40)], rec.roi or model.roi)
    r = cascading_randomisation(model, x, "visualbackprop")
    fc = [n for n, k in zip(r.layers, r.kinds, strict=True) if k == "linear"]
    assert fc and set(fc) <= set(r.unchanged_layers)
    n_fc = len(fc)
    np.testing.assert_array_equal(r.masks[n_fc - 1], r.original)
    assert r.after_all_conv < 0.6
    assert not r.flagged


class EdgeMap(torch.nn.Module):
    """A "method" stand-in: a model whose layers never reach the mask (for the flag)."""

    def __init__(self) -> None:
        super().__init__()
        self.features = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.ReLU())
        self.head = torch.nn.Linear(4, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x).mean((2, 3)))


def test_a_mask_that_ignores_the_weights_is_flagged(monkeypatch):
    """The check flags a method whose masks stay the same however the model is randomised."""
    import pilotnet.explain.sanity as sanity

    edges = np.random.default_rng(2).random((16, 16))
    monkeypatch.setattr(sanity, "_mask", lambda model, x, method: edges)
    r = cascading_randomisation(EdgeMap(), torch.rand(1, 3, 16, 16), "edges")
    assert r.flagged and r.unchanged_layers == r.layers
    assert np.all(r.ssim == pytest.approx(1.0))


def test_batched_randomisation_equals_one_frame_at_a_time():
    """Every frame's masks, correlations and SSIMs are those of its own one-frame run."""
    from pilotnet.explain.sanity import cascading_randomisation_batch

    torch.manual_seed(3)
    model = PilotNet().eval()
    x = torch.rand(3, 3, 66, 200) * 255
    batch = cascading_randomisation_batch(model, x, "gradient", seed=5)
    for b in range(3):
        one = cascading_randomisation(model, x[b : b + 1], "gradient", seed=5)
        assert batch[b].layers == one.layers
        np.testing.assert_allclose(batch[b].masks, one.masks, atol=1e-5)
        np.testing.assert_allclose(batch[b].rank_correlation, one.rank_correlation, atol=1e-4)


def test_data_randomisation_of_a_model_against_itself_and_against_another():
    """The same weights give the same masks (correlation 1, SSIM 1, flagged); a network with
    other weights gives other masks, frame by frame."""
    from pilotnet.explain.sanity import data_randomisation

    torch.manual_seed(0)
    model = PilotNet().eval()
    torch.manual_seed(1)
    other = PilotNet().eval()
    x = torch.rand(2, 3, 66, 200) * 255
    same = data_randomisation(model, model, x, ["visualbackprop", "gradient"])
    for r in same.values():
        assert r.rank_correlation.shape == (2,) and r.flagged
        np.testing.assert_allclose(r.rank_correlation, 1.0, atol=1e-9)
        np.testing.assert_allclose(r.ssim, 1.0, atol=1e-9)
    diff = data_randomisation(model, other, x, ["gradient"])["gradient"]
    assert not diff.flagged and np.all(diff.rank_correlation < 0.9)
    for b in range(2):
        assert diff.rank_correlation[b] == pytest.approx(
            spearman(diff.original[b], diff.shuffled[b])
        )
