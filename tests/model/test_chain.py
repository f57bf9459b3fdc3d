"""ChainNet as plain data: every imported model's architecture survives a JSON round trip."""

import json
from pathlib import Path

import pytest
import torch

from pilotnet import PilotNet
from pilotnet.model.chain import chain_from_spec, chain_spec, module_from_spec
from pilotnet.model.state_dict import load_state_dict_model

SHARED = Path(__file__).resolve().parents[2].parent / "shared/data"


def roundtrip(model):
    spec = json.loads(json.dumps(chain_spec(model)))  # plain data, nothing pickled
    rebuilt = chain_from_spec(spec)
    rebuilt.load_state_dict(model.state_dict())
    return rebuilt.eval()


def test_a_state_dict_import_round_trips_exactly(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "sd.pt"
    torch.save(PilotNet().state_dict(), path)
    model = load_state_dict_model(path, normalize="x/127.5-1", activation="leaky_relu:0.2").model
    x = torch.rand(2, 3, 66, 200) * 255
    with torch.no_grad():
        torch.testing.assert_close(roundtrip(model)(x), model(x), rtol=0, atol=0)


@pytest.mark.skipif(
    not (SHARED / "keras-behavioral-cloning/model.h5").exists(), reason="needs ../shared/data"
)
def test_the_shared_keras_model_round_trips_exactly():
    from pilotnet.model.keras import load_keras_h5

    imp = load_keras_h5(SHARED / "keras-behavioral-cloning/model.h5")
    x = torch.rand(1, *imp.input_shape) * 255
    with torch.no_grad():
        torch.testing.assert_close(roundtrip(imp.model)(x), imp.model(x), rtol=0, atol=0)


def test_unknown_or_broken_layers_are_refused():
    with pytest.raises(ValueError, match="unknown layer type 'Transformer'"):
        module_from_spec({"type": "Transformer"})
    with pytest.raises(ValueError, match="bad field"):
        module_from_spec({"type": "Conv2d", "in": 3})
