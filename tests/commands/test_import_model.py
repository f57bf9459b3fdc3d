"""`pilotnet import model` and `pilotnet info MODEL`, run through the command line."""

import json
from pathlib import Path

import pytest
import torch

from pilotnet import PilotNet
from pilotnet.cli import main
from pilotnet.model.formats import load_chain_checkpoint

RALLY = (
    Path(__file__).resolve().parents[2].parent / "shared/data/rally-estonia-pilotnet/nvidia-v2.pt"
)


def test_import_then_info_of_a_state_dict_with_a_card_from_flags(tmp_path, capsys):
    torch.manual_seed(0)
    src = tmp_path / "sd.pt"
    torch.save(PilotNet().state_dict(), src)
    out = tmp_path / "imported.pt"
    args = ["import", "model", str(src), "--out", str(out), "--normalize", "x/127.5-1"]
    args += ["--output-unit", "road_wheel_deg", "--colour", "YUV", "--crop", "0,0.4,1,0.5"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "5 conv layers, 252,219 parameters, input 66x200 YUV" in text and f"wrote {out}" in text
    card = load_chain_checkpoint(out).card
    assert card.output.unit == "road_wheel_deg" and card.input.crop.top == pytest.approx(0.4)
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (
        info["format"] == "imported checkpoint"
        and info["card"]["output"]["unit"] == "road_wheel_deg"
    )
    # The output exists: a second import is refused without --overwrite, in one line.
    assert main(args) == 1
    assert "already exists" in capsys.readouterr().err


@pytest.mark.skipif(not RALLY.exists(), reason="needs ../shared/data (the Rally Estonia model)")
def test_the_rally_estonia_model_imports_with_its_input_size(tmp_path, capsys):
    out = tmp_path / "rally.pt"
    args = ["import", "model", str(RALLY), "--out", str(out), "--activation", "leaky_relu"]
    assert main(args + ["--input-size", "68x264", "--output-unit", "steering_wheel_deg"]) == 0
    assert "input 68x264 RGB" in capsys.readouterr().out
    assert load_chain_checkpoint(out).card.input.size == (68, 264)


def test_bad_flags_and_files_are_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(
            ["import", "model", "x.h5", "--out", str(tmp_path / "o.pt"), "--input-size", "66by200"]
        )
    assert e.value.code == 2
    assert (
        main(["import", "model", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "o.pt")])
        == 1
    )
    assert "missing.h5: no such file" in capsys.readouterr().err
