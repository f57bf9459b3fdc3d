"""VisualBackProp on other people's chains: BatchNorm, LeakyReLU and ELU, pooling, padding, sizes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from pilotnet import visual_backprop
from pilotnet.explain.visualbackprop import feature_levels
from pilotnet.model.chain import Affine, ChainNet

RALLY = Path(__file__).resolve().parents[2].parent / "shared/data/rally-estonia-pilotnet"


def chain() -> ChainNet:
    """Conv+BN+LeakyReLU, max-pool, TF-'same' asymmetric pad + conv + ELU, strided conv + ReLU."""
    torch.manual_seed(0)
    features = nn.Sequential(
        nn.Conv2d(3, 6, 5, 2),
        nn.BatchNorm2d(6),
        nn.LeakyReLU(0.1),
        nn.MaxPool2d(2),
        nn.ZeroPad2d((1, 2, 1, 2)),
        nn.Conv2d(6, 8, 4, 1),
        nn.ELU(),
        nn.Conv2d(8, 8, 3, 2, padding=1),
        nn.ReLU(),
    )
    for m in features:
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.3, 0.3)
            m.running_var.uniform_(0.5, 2.0)
    head = nn.Sequential(nn.Flatten(), nn.LazyLinear(1))
    model = ChainNet(Affine(1 / 127.5, -1.0), features, head)
    model(torch.zeros(1, 3, 45, 61))  # materialise the lazy layer
    return model.eval()


def scatter(m: torch.Tensor, k, s, p, size) -> torch.Tensor:
    """Ones-weight deconvolution by loops: each value added to its k x k block, cropped to size."""
    b, h, w = m.shape
    out = torch.zeros(b, *size, dtype=torch.float64)
    for i in range(h):
        for j in range(w):
            for di in range(k[0]):
                for dj in range(k[1]):
                    oi, oj = i * s[0] - p[0] + di, j * s[1] - p[1] + dj
                    if 0 <= oi < size[0] and 0 <= oj < size[1]:
                        out[:, oi, oj] += m[:, i, j].double()
    return out


def reference(model: ChainNet, x: torch.Tensor) -> torch.Tensor:
    """The paper's steps written out for this chain: positive part of each tap, averaged."""
    f = model.features
    with torch.no_grad():
        a = model.normalize(x)
        taps = {}
        for idx, layer in enumerate(f):
            a = layer(a)
            taps[idx] = a.clamp(min=0).mean(1)
    # (tap index, kernel, stride, leading padding) of each scaling step, bottom first
    steps = [
        (2, (5, 5), (2, 2), (0, 0)),
        (3, (2, 2), (2, 2), (0, 0)),
        (6, (4, 4), (1, 1), (1, 1)),
        (8, (3, 3), (2, 2), (1, 1)),
    ]
    maps = [taps[t] for t, *_ in steps]
    sizes = [tuple(m.shape[-2:]) for m in maps]
    inter = maps[-1].double()
    for i in range(len(maps) - 2, -1, -1):
        _, k, s, p = steps[i + 1]
        inter = maps[i].double() * scatter(inter, k, s, p, sizes[i])
    _, k, s, p = steps[0]
    full = scatter(inter, k, s, p, tuple(x.shape[-2:]))
    flat = full.flatten(1)
    lo, hi = flat.min(1).values[:, None, None], flat.max(1).values[:, None, None]
    return (full - lo) / (hi - lo)


def test_levels_of_a_chain_with_batchnorm_pooling_and_padding():
    levels = feature_levels(chain())
    assert [lv.kind for lv in levels] == ["conv", "pool", "conv", "conv"]
    assert [type(lv.tap).__name__ for lv in levels] == ["LeakyReLU", "MaxPool2d", "ELU", "ReLU"]
    assert levels[2].level.padding == (1, 1)  # the ZeroPad2d's leading side
    assert levels[3].level.stride == (2, 2) and levels[3].level.padding == (1, 1)


def test_the_mask_equals_the_papers_steps_written_out_for_the_chain():
    model = chain()
    x = torch.rand(2, 3, 45, 61) * 255
    r = visual_backprop(model, x)
    assert r.mask.shape == (2, 1, 45, 61)
    assert len(r.averaged) == 4
    torch.testing.assert_close(r.mask[:, 0].double(), reference(model, x), rtol=1e-5, atol=1e-6)


def test_a_conv_followed_by_something_else_is_refused():
    bad = nn.Sequential(nn.Conv2d(3, 4, 3), nn.Upsample(scale_factor=2), nn.ReLU(), nn.Flatten())
    with pytest.raises(ValueError, match="ReLU"):
        feature_levels(bad)


@pytest.mark.skipif(not (RALLY / "nvidia-v2.pt").exists(), reason="needs ../shared/data")
def test_the_rally_estonia_model_looks_at_the_road_in_its_own_frame():
    """On its real frame the mask has the input's size and its mass lies on the road, not the sky
    or the forest above the horizon (the crop's top rows)."""
    from pilotnet.model.state_dict import load_state_dict_model

    imp = load_state_dict_model(
        RALLY / "nvidia-v2.pt", activation="leaky_relu", input_size=(68, 264)
    )
    rgb = cv2.cvtColor(cv2.imread(str(RALLY / "frame-with-overlay.png")), cv2.COLOR_BGR2RGB)
    s = rgb.shape[1] / 1920
    x0, x1, y0, y1 = (round(v * s) for v in (300, 1620, 570, 914))
    crop = cv2.resize(rgb[y0:y1, x0:x1], (264, 68), interpolation=cv2.INTER_AREA)
    x = torch.from_numpy(crop.transpose(2, 0, 1).copy()).float()[None]
    mask = visual_backprop(imp.model, x).mask[0, 0].numpy()
    assert mask.shape == (68, 264) and np.isfinite(mask).all()
    assert mask.max() == pytest.approx(1.0) and mask.min() == pytest.approx(0.0)
    road = mask[20:, 90:200].mean()  # the gravel road ahead and its right edge
    assert road > 20 * mask[:20, :80].mean()  # the forest, top left
    assert road > 20 * mask[:, 220:].mean()  # the verge and field, right
