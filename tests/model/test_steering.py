"""Any model as the explorer runs it: prepared as its card says, 1/r out."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from pilotnet import PilotNet, to_network_input, visual_backprop
from pilotnet.model.card import InputSpec, ModelCard, OutputSpec
from pilotnet.model.checkpoint import resolve_model
from pilotnet.model.formats import ImportOptions
from pilotnet.model.roi import Roi
from pilotnet.model.steering import SteeringModel, input_spec, model_input
from pilotnet.options import OUTPUT_UNITS

RALLY = Path(__file__).resolve().parents[2].parent / "shared/data/rally-estonia-pilotnet"


class Constant(nn.Module):
    """Outputs the same value for every image: the conversion is all that is left to test."""

    def __init__(self, value: float):
        super().__init__()
        self.value = nn.Parameter(torch.tensor(float(value)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.value.expand(x.shape[0], 1)


def output_spec(unit: str) -> OutputSpec:
    return OutputSpec(unit, full_scale_deg=25.0 if unit == "normalized" else None)  # type: ignore[arg-type]


def test_a_normalised_output_is_1_over_r_of_its_road_wheel_angle_by_hand():
    card = ModelCard(output=OutputSpec("normalized", full_scale_deg=25.0, wheelbase_m=2.5))
    got = float(SteeringModel(Constant(0.5), card)(torch.zeros(1, 3, 4, 4)).detach())
    assert got == pytest.approx(math.tan(math.radians(12.5)) / 2.5, rel=1e-6)


@pytest.mark.parametrize("unit", OUTPUT_UNITS)
def test_every_output_unit_converts_as_the_card_does_in_numpy(unit):
    card = ModelCard(output=output_spec(unit))
    for y in (-0.7, 0.0, 0.3):
        got = float(SteeringModel(Constant(y), card)(torch.zeros(2, 3, 4, 4))[1, 0].detach())
        assert got == pytest.approx(float(card.output.to_inverse_radius(y)), rel=1e-5, abs=1e-9)


def test_model_input_crops_resizes_and_orders_channels_as_the_card_says():
    frame = np.zeros((100, 200, 3), np.uint8)
    frame[:, :100] = (10, 20, 30)  # the left half, which the crop keeps
    frame[:, 100:] = (200, 200, 200)
    spec = InputSpec(crop=Roi(0.0, 0.0, 0.5, 1.0), size=(32, 48), colour="BGR")
    model = SteeringModel(Constant(0.0), ModelCard(input=spec))
    x = model_input(model, frame)
    assert x.shape == (1, 3, 32, 48)
    assert [float(x[0, c].mean()) for c in range(3)] == [30.0, 20.0, 10.0]


def test_pilotnet_without_a_card_takes_its_own_66x200_yuv_input():
    model = PilotNet().eval()
    model.roi = Roi(0.1, 0.4, 0.8, 0.5)
    frame = np.random.default_rng(0).integers(0, 255, (120, 320, 3), np.uint8)
    assert input_spec(model).size == (66, 200) and input_spec(model).colour == "YUV"
    torch.testing.assert_close(model_input(model, frame), to_network_input(frame, model.roi))


def _state_dict_file(tmp_path: Path) -> tuple[PilotNet, Path]:
    torch.manual_seed(0)
    net = PilotNet().eval()
    path = tmp_path / "sd.pt"
    torch.save(net.state_dict(), path)
    return net, path


def test_a_state_dict_file_is_served_with_its_outputs_and_says_what_was_assumed(tmp_path):
    net, path = _state_dict_file(tmp_path)
    model, label, notes = resolve_model(path, ImportOptions(normalize="x/127.5-1"))
    assert isinstance(model, SteeringModel) and "state_dict" in label
    assert any("no model card" in n for n in notes)
    x = torch.rand(2, 3, 66, 200) * 255
    with torch.no_grad():
        torch.testing.assert_close(model(x), net(x), rtol=1e-5, atol=1e-6)


def test_flags_replace_single_card_fields(tmp_path):
    _, path = _state_dict_file(tmp_path)
    opts = ImportOptions(
        normalize="x/127.5-1", colour="BGR", output_unit="road_wheel_deg", crop=Roi(0, 0.5, 1, 0.5)
    )
    model, _, notes = resolve_model(path, opts)
    assert model.card.input.colour == "BGR" and model.card.output.unit == "road_wheel_deg"
    assert model.card.input.crop == Roi(0, 0.5, 1, 0.5) == model.roi
    assert not any("no model card" in n for n in notes)


def test_the_wrapper_leaves_visualbackprop_the_networks_own_mask(tmp_path):
    net, path = _state_dict_file(tmp_path)
    model, _, _ = resolve_model(path, ImportOptions(normalize="x/127.5-1"))
    x = torch.rand(1, 3, 66, 200) * 255
    torch.testing.assert_close(visual_backprop(model, x).mask, visual_backprop(net, x).mask)


@pytest.mark.skipif(
    not (RALLY / "nvidia-v2.pt").exists(),
    reason="needs ../shared/data/rally-estonia-pilotnet (a third party's trained model)",
)
def test_the_rally_estonia_model_takes_its_68x264_input_and_gives_a_mask_of_that_size():
    opts = ImportOptions(activation="leaky_relu", input_size=(68, 264))  # as their code says
    model, _, _ = resolve_model(RALLY / "nvidia-v2.pt", opts)
    assert input_spec(model).size == (68, 264)
    frame = np.random.default_rng(1).integers(0, 255, (604, 1090, 3), np.uint8)
    vbp = visual_backprop(model, model_input(model, frame))
    assert vbp.mask.shape == (1, 1, 68, 264)
