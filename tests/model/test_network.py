"""PilotNet as published: layer sizes, parameter count, fixed normaliser, input and output shapes."""

from __future__ import annotations

import torch
from torch import nn

from pilotnet import PilotNet, PilotNetConfig, count_parameters


def test_parameter_count_is_the_published_252219():
    """5 conv + FC 1152-100-50-10-1 is exactly 252,219 trainable parameters (not ~1.6 M)."""
    assert count_parameters(PilotNet()) == 252_219


def test_layers_are_the_published_ones():
    """conv 24@5x5/2, 36@5x5/2, 48@5x5/2, 64@3x3/1, 64@3x3/1, each followed by ReLU; FC 100, 50, 10, 1."""
    model = PilotNet()
    convs = [m for m in model.features if isinstance(m, nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride, c.padding) for c in convs] == [
        (24, (5, 5), (2, 2), (0, 0)),
        (36, (5, 5), (2, 2), (0, 0)),
        (48, (5, 5), (2, 2), (0, 0)),
        (64, (3, 3), (1, 1), (0, 0)),
        (64, (3, 3), (1, 1), (0, 0)),
    ]
    kinds = [type(m) for m in model.features]
    assert kinds == [nn.Conv2d, nn.ReLU] * 5
    linears = [m for m in model.head if isinstance(m, nn.Linear)]
    assert [(fc.in_features, fc.out_features) for fc in linears] == [
        (1152, 100),
        (100, 50),
        (50, 10),
        (10, 1),
    ]


def test_feature_map_sizes():
    """66x200 gives 31x98, 14x47, 5x22, 3x20, 1x18, so the flattened size is 64 * 18 = 1152."""
    assert PilotNetConfig().feature_sizes() == [(31, 98), (14, 47), (5, 22), (3, 20), (1, 18)]


def test_normalisation_is_hard_coded_with_no_parameters():
    """The normaliser maps 0 -> -1 and 255 -> 1 and has nothing to train."""
    model = PilotNet()
    assert list(model.normalize.parameters()) == []
    assert not any(n.startswith("normalize") for n, _ in model.named_parameters())
    x = torch.tensor([0.0, 127.5, 255.0])
    torch.testing.assert_close(model.normalize(x), torch.tensor([-1.0, 0.0, 1.0]))


def test_batched_input_gives_one_inverse_radius_per_image():
    """(B, 3, 66, 200) YUV planes in 0..255 -> (B, 1)."""
    out = PilotNet().eval()(torch.rand(5, 3, 66, 200) * 255)
    assert out.shape == (5, 1)


def test_config_round_trips_through_a_dict():
    """The checkpoint stores the config as a plain dict; it rebuilds the same network."""
    cfg = PilotNetConfig()
    assert PilotNetConfig.from_dict(cfg.to_dict()) == cfg
