"""Model descriptions: the sizes every layer really produces, for PilotNet and imported models."""

from pathlib import Path

import pytest

from pilotnet import PilotNet
from pilotnet.model.describe import describe_layers
from pilotnet.model.state_dict import load_state_dict_model

RALLY = (
    Path(__file__).resolve().parents[2].parent / "shared/data/rally-estonia-pilotnet/nvidia-v2.pt"
)


def test_pilotnet_layers_have_the_papers_sizes():
    layers = describe_layers(PilotNet(), (3, 66, 200))
    convs = [layer for layer in layers if layer.kind == "conv"]
    assert [c.output for c in convs] == [
        (24, 31, 98),
        (36, 14, 47),
        (48, 5, 22),
        (64, 3, 20),
        (64, 1, 18),
    ]
    assert [c.stride for c in convs] == [(2, 2)] * 3 + [(1, 1)] * 2
    assert [d.channels for d in layers if d.kind == "dense"] == [100, 50, 10, 1]
    assert next(x for x in layers if x.kind == "flatten").output == (1152,)
    assert sum(x.parameters for x in layers) == 252_219
    assert layers[0].name == "normalize" and layers[1].to_dict()["kernel"] == (5, 5)


@pytest.mark.skipif(not RALLY.exists(), reason="needs ../shared/data (the Rally Estonia model)")
def test_an_imported_model_with_batchnorm_and_leaky_relu():
    imp = load_state_dict_model(RALLY, activation="leaky_relu", input_size=(68, 264))
    layers = describe_layers(imp.model, imp.input_shape)
    assert [x.output for x in layers if x.kind == "conv"][-1] == (64, 1, 26)
    assert {x.activation for x in layers if x.kind == "activation"} == {"leaky_relu:0.01"}
    assert len([x for x in layers if x.kind == "batchnorm"]) == 7
