"""Any model file by its bytes, and imported models as self-describing checkpoints."""

import os
from pathlib import Path

import pytest
import torch

from pilotnet import PilotNet, load_model
from pilotnet.errors import CheckpointError
from pilotnet.model.checkpoint import SHIPPED_MODEL
from pilotnet.model.formats import (
    ImportOptions,
    load_chain_checkpoint,
    model_info,
    open_model,
    save_chain_checkpoint,
    sniff,
)

os.environ.setdefault("KERAS_BACKEND", "torch")
SHARED = Path(__file__).resolve().parents[2].parent / "shared/data"


def pilotnet_state_dict(tmp_path: Path) -> tuple[PilotNet, Path]:
    torch.manual_seed(0)
    net = PilotNet().eval()
    path = tmp_path / "sd.pt"
    torch.save(net.state_dict(), path)
    return net, path


def test_each_kind_of_file_is_told_by_its_bytes(tmp_path):
    net, sd = pilotnet_state_dict(tmp_path)
    ts = tmp_path / "m.ts"
    torch.jit.script(net).save(ts)
    ep = tmp_path / "m.pt2"
    torch.export.save(torch.export.export(net, (torch.zeros(1, 3, 66, 200),)), ep)
    assert [sniff(p) for p in (sd, ts, ep, SHIPPED_MODEL)] == [
        "torch",
        "torchscript",
        "torch.export",
        "torch",
    ]
    assert open_model(SHIPPED_MODEL).kind == "pilotnet checkpoint"
    assert open_model(sd, ImportOptions(normalize="x/127.5-1")).kind == "state_dict"
    assert open_model(ts, ImportOptions(input_size=(66, 200))).kind == "torchscript"
    assert open_model(ep).kind == "torch.export"


def test_an_imported_checkpoint_round_trips_with_the_same_outputs_and_card(tmp_path):
    net, sd = pilotnet_state_dict(tmp_path)
    loaded = open_model(sd, ImportOptions(normalize="x/127.5-1"))
    out = save_chain_checkpoint(tmp_path / "imported.pt", loaded)
    back = load_chain_checkpoint(out)
    x = torch.rand(2, 3, 66, 200) * 255
    with torch.no_grad():
        torch.testing.assert_close(back.model(x), net(x), rtol=0, atol=0)
    assert back.card == loaded.card and back.kind == "imported checkpoint"
    assert open_model(out).kind == "imported checkpoint"
    with pytest.raises(
        CheckpointError, match="an imported model, not a PilotNet checkpoint to train from"
    ):
        load_model(out)  # the explorer does not run these yet, and says so


def test_model_info_lists_format_layers_input_and_output(tmp_path):
    _, sd = pilotnet_state_dict(tmp_path)
    info = model_info(open_model(sd))
    assert info["format"] == "state_dict" and info["parameters"] == 252_219
    assert info["input"] == {"channels": 3, "height": 66, "width": 200}
    assert [layer["output"] for layer in info["layers"] if layer["kind"] == "conv"][-1] == (
        64,
        1,
        18,
    )
    assert "inverse turning radius" in info["output"]
    assert any("no model card" in n for n in info["notes"])


@pytest.mark.skipif(
    not (SHARED / "keras-behavioral-cloning/model.h5").exists(), reason="needs ../shared/data"
)
def test_the_shared_keras_model_is_found_by_its_hdf5_bytes():
    loaded = open_model(SHARED / "keras-behavioral-cloning/model.h5")
    assert loaded.kind == "keras h5" and loaded.card.input.size == (68, 204)


def test_a_missing_file_is_one_line(tmp_path):
    with pytest.raises(CheckpointError, match="no such file"):
        open_model(tmp_path / "nope.h5")
