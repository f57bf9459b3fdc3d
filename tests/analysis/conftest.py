"""Fixtures of the analysis tests: small real drive logs written by the project's writer, a model."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from pilotnet.logs.writer import RecordingWriter
from pilotnet.model.checkpoint import save_checkpoint
from pilotnet.model.network import PilotNet
from pilotnet.model.preprocess import to_network_input
from pilotnet.model.roi import Roi

DEMO_ROAD = Path(__file__).resolve().parents[2] / "static" / "demo_road.jpg"


def road_frames(n: int, width: int = 320, height: int = 180) -> list[np.ndarray]:
    """n distinct RGB frames: the bundled road photo, scaled and panned by 3 px per frame."""
    base = cv2.cvtColor(cv2.imread(str(DEMO_ROAD)), cv2.COLOR_BGR2RGB)
    base = cv2.resize(base, (width, height), interpolation=cv2.INTER_AREA)
    return [np.ascontiguousarray(np.roll(base, 3 * i, axis=1)) for i in range(n)]


def write_log(
    path: Path, n: int = 30, corrupt: frozenset[int] = frozenset(), gap: range = range(0)
) -> Path:
    """A log at 20 fps with steering 0.01*sin at 50 Hz (none during `gap` frames); frames in
    `corrupt` hold bytes that do not decode."""
    with RecordingWriter(path, roi=Roi(0.0, 0.4, 1.0, 0.5), source="analysis test") as w:
        steer_t = 0
        for i, img in enumerate(road_frames(n)):
            t = i * 50_000_000
            while steer_t <= t:
                if not any(g * 50_000_000 - 2e8 <= steer_t <= g * 50_000_000 + 2e8 for g in gap):
                    w.add_steering(steer_t, 0.01 * np.sin(steer_t / 3e8))
                steer_t += 20_000_000
            if i in corrupt:
                w.add_frame(t, b"\xff\xd8\xff\xe0" + b"\x00garbage" * 20)
            else:
                w.add_frame(t, img)
    return path


def sensitive_model(seed: int) -> PilotNet:
    """Seeded PilotNet whose output moves with the image (last layer scaled up by 1e4)."""
    torch.manual_seed(seed)
    model = PilotNet().eval()
    with torch.no_grad():
        model.head[-1].weight.mul_(1e4)
        model.head[-1].bias.zero_()
        model.head[-1].bias.sub_(model(to_network_input(road_frames(1)[0], Roi()))[0])
    return model


@pytest.fixture(scope="session")
def logs(tmp_path_factory) -> list[Path]:
    """Three logs: a plain one, one with two unreadable frames, one with a steering gap."""
    d = tmp_path_factory.mktemp("logs")
    return [
        write_log(d / "plain.mcap", 23),
        write_log(d / "damaged.mcap", 17, corrupt=frozenset({4, 5})),
        write_log(d / "gap.mcap", 19, gap=range(8, 11)),
    ]


@pytest.fixture(scope="session")
def hole_log(tmp_path_factory) -> Path:
    """A log whose frames 3, 4 and 5 do not decode."""
    return write_log(tmp_path_factory.mktemp("hole") / "hole.mcap", 12, frozenset({3, 4, 5}))


@pytest.fixture(scope="session")
def models(tmp_path_factory) -> tuple[Path, Path]:
    """Two checkpoints of different seeded sensitive models."""
    d = tmp_path_factory.mktemp("models")
    a = save_checkpoint(d / "a.pt", sensitive_model(1), Roi())
    b = save_checkpoint(d / "b.pt", sensitive_model(2), Roi())
    return a, b
