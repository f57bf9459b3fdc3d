"""PilotNet exactly as published: fixed normalisation, 5 conv layers, 3 hidden fully connected layers.

Bojarski et al. 2016 (arXiv 1604.07316), Figure 4: input 3@66x200 YUV planes, conv 24@5x5/2,
36@5x5/2, 48@5x5/2, 64@3x3/1, 64@3x3/1 (each followed by ReLU), flatten 1152, FC 100, 50, 10 and one
output, the inverse turning radius 1/r in 1/m. 252,219 trainable parameters. The paper's figure
mentions "1164 neurons", which is the flattened size of a slightly different input; adding a
1164-unit layer (as many public ports do) gives ~1.6 M parameters and is not PilotNet.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from pilotnet.model.roi import Roi


@dataclass(frozen=True)
class ConvSpec:
    """One convolutional layer: output channels, square kernel, stride (no padding, as published)."""

    channels: int
    kernel: int
    stride: int


@dataclass(frozen=True)
class PilotNetConfig:
    """The network's shape. The defaults are the published PilotNet; change them only to experiment."""

    height: int = 66  # input rows (YUV planes)
    width: int = 200  # input columns
    in_channels: int = 3  # Y, U, V
    convs: tuple[ConvSpec, ...] = field(
        default_factory=lambda: (
            ConvSpec(24, 5, 2),
            ConvSpec(36, 5, 2),
            ConvSpec(48, 5, 2),
            ConvSpec(64, 3, 1),
            ConvSpec(64, 3, 1),
        )
    )
    hidden: tuple[int, ...] = (100, 50, 10)  # the fully connected "controller"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PilotNetConfig:
        convs = tuple(ConvSpec(**c) if isinstance(c, dict) else ConvSpec(*c) for c in d["convs"])
        return cls(
            height=int(d["height"]),
            width=int(d["width"]),
            in_channels=int(d["in_channels"]),
            convs=convs,
            hidden=tuple(int(h) for h in d["hidden"]),
        )

    def feature_sizes(self) -> list[tuple[int, int]]:
        """(h, w) of each conv layer's output: 31x98, 14x47, 5x22, 3x20, 1x18 for the defaults."""
        h, w, sizes = self.height, self.width, []
        for c in self.convs:
            h, w = (h - c.kernel) // c.stride + 1, (w - c.kernel) // c.stride + 1
            sizes.append((h, w))
        return sizes


class Normalize(nn.Module):
    """The paper's hard-coded normaliser: maps 0..255 to -1..1. No parameters, never trained."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x / 127.5 - 1.0


class PilotNet(nn.Module):
    """PilotNet: (B, 3, 66, 200) YUV planes with values 0..255 -> (B, 1) inverse turning radius (1/m)."""

    # Set by load_model and untrained_model: the ROI it reads and where its weights came from.
    roi: Roi
    provenance: dict

    def __init__(self, config: PilotNetConfig | None = None):
        super().__init__()
        self.config = config or PilotNetConfig()
        cfg = self.config
        self.normalize = Normalize()
        layers: list[nn.Module] = []
        in_ch = cfg.in_channels
        for c in cfg.convs:
            layers += [nn.Conv2d(in_ch, c.channels, c.kernel, c.stride), nn.ReLU()]
            in_ch = c.channels
        self.features = nn.Sequential(*layers)
        h, w = cfg.feature_sizes()[-1]
        if h < 1 or w < 1:
            raise ValueError(f"input {cfg.height}x{cfg.width} is too small for the conv stack")
        head: list[nn.Module] = [nn.Flatten()]
        n = in_ch * h * w  # 64 * 1 * 18 = 1152 for the published sizes
        for m in cfg.hidden:
            head += [nn.Linear(n, m), nn.ReLU()]
            n = m
        head.append(nn.Linear(n, 1))
        self.head = nn.Sequential(*head)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.normalize(x)  # (B, 3, 66, 200) in -1..1
        x = self.features(x)  # (B, 64, 1, 18)
        return self.head(x)  # (B, 1)

    def forward_with_features(
        self, x: torch.Tensor, keep: Callable[[torch.Tensor], torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The same forward pass, also returning `keep(map)` for each conv layer's map after ReLU.

        VisualBackProp reads these maps (keep = channel mean, so a large batch never holds all
        five full feature stacks). Taking them here rather than through forward hooks saves five
        hook calls per pass, a tenth of the mask's whole cost at batch 1.
        """
        x = self.normalize(x)
        kept = []
        for layer in self.features:
            x = layer(x)
            if isinstance(layer, nn.ReLU):
                kept.append(x if keep is None else keep(x))  # (B, 24, 31, 98) ... (B, 64, 1, 18)
        return self.head(x), kept


def count_parameters(model: nn.Module) -> int:
    """Trainable parameters; 252,219 for the published PilotNet."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
