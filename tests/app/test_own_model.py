"""The explorer on a user's own model: its input size, its layers, its output unit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from app_helpers import road_frames, write_drive
from torch import nn
from wire_helpers import wait_for

from app import monitor
from app.analysis import Analyzer
from app.session import ClientSession
from app.shared import Shared
from pilotnet.model.card import InputSpec, ModelCard, OutputSpec
from pilotnet.model.chain import Affine, ChainNet
from pilotnet.model.checkpoint import resolve_model
from pilotnet.model.formats import ImportOptions
from pilotnet.model.roi import Roi
from pilotnet.model.steering import SteeringModel, describe_model


def own_model() -> SteeringModel:
    """Three convs with BatchNorm, LeakyReLU and a max-pool, 48x96 BGR in, degrees out."""
    torch.manual_seed(3)
    features = nn.Sequential(
        nn.Conv2d(3, 8, 5, stride=2),
        nn.BatchNorm2d(8),
        nn.LeakyReLU(0.1),
        nn.MaxPool2d(2),
        nn.Conv2d(8, 12, 3),
        nn.LeakyReLU(0.1),
        nn.Conv2d(12, 16, 3),
        nn.ELU(),
    )
    head = nn.Sequential(nn.Flatten(), nn.Linear(16 * 7 * 19, 10), nn.ReLU(), nn.Linear(10, 1))
    net = ChainNet(Affine(1 / 127.5, -1.0), features, head).eval()
    card = ModelCard(
        InputSpec(crop=Roi(0.0, 0.4, 1.0, 0.5), size=(48, 96), colour="BGR"),
        OutputSpec("road_wheel_deg"),
    )
    return SteeringModel(net, card, "test model")


def test_the_analysis_follows_the_models_size_levels_and_unit():
    model = own_model()
    frame = road_frames(1)[0]
    a = Analyzer(model).analyse(frame, model.roi)
    assert a.roi_rgb.shape == (48, 96, 3) and a.mask.shape == (48, 96)
    assert a.level_names == ("conv1", "pool1", "conv2", "conv3")
    with torch.no_grad():
        degrees = float(model.net(a.x))
    assert a.prediction == pytest.approx(float(model.card.output.to_inverse_radius(degrees)))


def test_the_layers_panel_names_each_level_and_the_final_mask_size():
    model = own_model()
    a = Analyzer(model).analyse(road_frames(1)[0], model.roi)
    assert "from conv3 down to pool1" in monitor.build_up_caption(3, 4, a.level_names)
    img = monitor.compose_layers(a, 4)
    assert img.shape[1] == monitor.WIDTH and img.dtype == np.uint8
    salient = monitor.salient_row(a)
    assert salient.shape[1] == monitor.WIDTH


def test_a_tab_on_an_own_model_renders_and_offers_every_build_up_step(tmp_path, viser_tab):
    _server, client, _wire = viser_tab
    shared = Shared.build([write_drive(tmp_path / "d.mcap", n=3)], own_model(), "test model")
    assert shared.level_names == ("conv1", "pool1", "conv2", "conv3")
    session = ClientSession(shared, client)
    session.start()
    try:
        wait_for(lambda: session.rendered.renders > 0, what="the first render")
        assert session.widgets.step.max == 4 and session.widgets.step.value == 4
        assert session.tab.snapshot().layer_step == 4
        wait_for(lambda: session.rendered.layers is not None, what="the layers panel")
    finally:
        session.close()


SHARED = Path(__file__).resolve().parents[2].parent / "shared/data"
THEIRS = {
    "keras": (
        SHARED / "keras-behavioral-cloning/model.h5",
        ImportOptions(output_unit="normalized", full_scale_deg=25.0),
        (68, 204),
    ),
    "rally-estonia": (
        SHARED / "rally-estonia-pilotnet/nvidia-v2.pt",
        ImportOptions(activation="leaky_relu", input_size=(68, 264)),
        (68, 264),
    ),
}


@pytest.mark.parametrize("name", sorted(THEIRS))
def test_a_third_partys_model_serves_with_masks_of_its_own_input_size(name, tmp_path, viser_tab):
    path, options, size = THEIRS[name]
    if not path.exists():
        pytest.skip(f"needs ../shared/data ({path.parent.name}: a third party's trained model)")
    model, label, _notes = resolve_model(path, options)
    _server, client, _wire = viser_tab
    shared = Shared.build([write_drive(tmp_path / "d.mcap", n=2)], model, label)
    session = ClientSession(shared, client)
    session.start()
    try:
        wait_for(lambda: session.rendered.renders > 0, what="the first render")
        a = Analyzer(model).analyse(road_frames(1)[0], model.roi)
        assert a.mask.shape == size and a.roi_rgb.shape[:2] == size
        assert np.isfinite(a.prediction)
        assert session.widgets.step.max == len(shared.level_names) >= 5
        lines = describe_model(model)
        assert lines[0].startswith(f"input {size[0]}x{size[1]} ")
        assert any(line.startswith("assumed: ") for line in lines), "the file did not say all"
    finally:
        session.close()
