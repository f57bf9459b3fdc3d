"""PyTorch state_dicts of PilotNet-shaped networks, rebuilt from their keys and shapes."""

from collections import OrderedDict
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from pilotnet import PilotNet
from pilotnet.errors import CheckpointError
from pilotnet.model.state_dict import load_state_dict_model, parse_activation

RALLY = Path(__file__).resolve().parents[2].parent / "shared/data/rally-estonia-pilotnet"
needs_rally = pytest.mark.skipif(
    not (RALLY / "nvidia-v2.pt").exists(), reason="needs ../shared/data (the Rally Estonia model)"
)


class RallyReference(nn.Module):
    """The Rally Estonia network written out by hand from their pilotnet.py, as the file holds it
    (no input BatchNorm): the independent reference for the rebuilt model."""

    def __init__(self) -> None:
        super().__init__()
        f: list[nn.Module] = []
        for c_in, c_out, k, s in [
            (3, 24, 5, 2),
            (24, 36, 5, 2),
            (36, 48, 5, 2),
            (48, 64, 3, 1),
            (64, 64, 3, 1),
        ]:
            f += [nn.Conv2d(c_in, c_out, k, stride=s), nn.BatchNorm2d(c_out), nn.LeakyReLU()]
        self.features = nn.Sequential(*f, nn.Flatten())
        self.regressor = nn.Sequential(
            nn.Linear(1664, 100), nn.BatchNorm1d(100), nn.LeakyReLU(),
            nn.Linear(100, 50), nn.BatchNorm1d(50), nn.LeakyReLU(),
            nn.Linear(50, 10), nn.LeakyReLU(), nn.Linear(10, 1),
        )  # fmt: skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.regressor(self.features(x))


@needs_rally
def test_the_rally_estonia_state_dict_saved_on_cuda_rebuilds_exactly():
    ref = RallyReference()
    ref.load_state_dict(torch.load(RALLY / "nvidia-v2.pt", map_location="cpu", weights_only=True))
    ref.eval()
    imp = load_state_dict_model(
        RALLY / "nvidia-v2.pt", activation="leaky_relu", input_size=(68, 264)
    )
    assert imp.input_shape == (3, 68, 264)
    x = torch.rand(3, 3, 68, 264) * 255
    with torch.no_grad():
        torch.testing.assert_close(imp.model(x), ref(x), rtol=0, atol=0)
    assert any("strides assumed" in n for n in imp.notes)


def rally_input(frame_rgb: np.ndarray) -> torch.Tensor:
    """Their NvidiaCropWide on the 1920x1208 frame (box x 300..1620, y 570..914, scale 0.2), here on
    the frame scaled by 0.568 as the shared PNG is."""
    s = frame_rgb.shape[1] / 1920
    x0, x1, y0, y1 = (round(v * s) for v in (300, 1620, 570, 914))
    crop = cv2.resize(frame_rgb[y0:y1, x0:x1], (264, 68), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(crop.transpose(2, 0, 1).copy()).float()[None]


@needs_rally
def test_the_rally_model_on_its_own_real_frame_gives_a_finite_steering():
    imp = load_state_dict_model(
        RALLY / "nvidia-v2.pt", activation="leaky_relu", input_size=(68, 264)
    )
    bgr = cv2.imread(str(RALLY / "frame-with-overlay.png"))
    with torch.no_grad():
        out = float(imp.model(rally_input(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))))
    assert (
        np.isfinite(out) and abs(out) < 10
    )  # their steering_angle; the overlay shows a gentle curve


@needs_rally
def test_without_an_input_size_the_import_picks_one_and_lists_what_else_fits():
    imp = load_state_dict_model(RALLY / "nvidia-v2.pt", activation="leaky_relu")
    note = next(n for n in imp.notes if "input size" in n)
    assert "61-68 x 261-268" in note and "give the input size" in note
    with pytest.raises(CheckpointError, match="gives 1152 features .* takes 1664"):
        load_state_dict_model(RALLY / "nvidia-v2.pt", input_size=(66, 200))


def test_the_projects_pilotnet_rebuilds_with_its_normalisation(tmp_path):
    torch.manual_seed(0)
    net = PilotNet().eval()
    path = tmp_path / "sd.pt"
    torch.save(net.state_dict(), path)
    imp = load_state_dict_model(path, normalize="x/127.5-1")
    assert imp.input_shape == (3, 66, 200)
    x = torch.rand(2, 3, 66, 200) * 255
    with torch.no_grad():
        torch.testing.assert_close(imp.model(x), net(x))
    bare = load_state_dict_model(path)
    assert any("no normalisation in the file" in n for n in bare.notes)


def test_nested_and_dataparallel_state_dicts(tmp_path):
    torch.manual_seed(1)
    net = PilotNet().eval()
    sd = OrderedDict(("module." + k, v) for k, v in net.state_dict().items())
    path = tmp_path / "ckpt.pt"
    torch.save({"epoch": 3, "model_state_dict": sd}, path)
    imp = load_state_dict_model(path, normalize="x/127.5-1", input_size=(66, 200))
    x = torch.rand(1, 3, 66, 200) * 255
    with torch.no_grad():
        torch.testing.assert_close(imp.model(x), net(x))


class Planted:
    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_a_pickle_with_code_is_refused_and_never_run(tmp_path):
    marker = tmp_path / "ran"
    evil = Planted()
    evil.marker = str(marker)
    path = tmp_path / "evil.pt"
    torch.save({"weight": evil}, path)
    with pytest.raises(CheckpointError, match="not a PyTorch weights file"):
        load_state_dict_model(path)
    assert not marker.exists()


def test_files_that_are_not_pilotnet_shaped_get_one_line(tmp_path):
    p = tmp_path / "x.pt"
    torch.save([1, 2, 3], p)
    with pytest.raises(CheckpointError, match="not a state_dict"):
        load_state_dict_model(p)
    torch.save({"rnn.weight": torch.zeros(2, 3, 4)}, p)
    with pytest.raises(CheckpointError, match="cannot tell what layer 'rnn' is"):
        load_state_dict_model(p)
    torch.save({"fc.weight": torch.zeros(1, 4), "fc.bias": torch.zeros(1)}, p)
    with pytest.raises(CheckpointError, match="not a chain of conv layers"):
        load_state_dict_model(p)
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(CheckpointError, match="text.pt: not a PyTorch weights file"):
        load_state_dict_model(tmp_path / "text.pt")


def test_activation_names():
    assert isinstance(parse_activation("relu"), nn.ReLU)
    assert parse_activation("leaky_relu:0.2").negative_slope == 0.2
    with pytest.raises(ValueError, match="not relu"):
        parse_activation("gelu")
