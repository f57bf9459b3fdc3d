"""saliency, evaluate and export take any model file and the import flags, as `import model` does."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest
import torch
from app_helpers import write_drive

import pilotnet.explain.figures
from pilotnet import PilotNet
from pilotnet.cli import main

DEMO = Path(__file__).resolve().parents[2] / "static" / "demo_road.jpg"


@pytest.fixture(autouse=True)
def quick_figures(monkeypatch):
    monkeypatch.setattr(pilotnet.explain.figures, "DPI", 40)


@pytest.fixture
def state_dict_file(tmp_path) -> Path:
    torch.manual_seed(0)
    path = tmp_path / "theirs.pt"
    torch.save(PilotNet().state_dict(), path)
    return path


def test_saliency_explains_a_state_dict_and_prints_what_it_assumed(
    tmp_path, state_dict_file, capsys
):
    img = cv2.resize(cv2.imread(str(DEMO)), (320, 180), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(tmp_path / "road.jpg"), img)
    argv = ["saliency", str(tmp_path / "road.jpg"), "--model", str(state_dict_file)]
    argv += ["--out", str(tmp_path / "figs"), "--format", "png", "--max-shift", "8"]
    argv += ["--normalize", "x/127.5-1", "--colour", "YUV", "--output-unit", "1/m"]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert "assumed: strides assumed from the kernels" in err
    assert (tmp_path / "figs" / "fig3_mask_creation.png").stat().st_size > 0


def test_evaluate_runs_open_loop_on_a_state_dict_in_its_output_unit(
    tmp_path, state_dict_file, capsys
):
    log = write_drive(tmp_path / "d.mcap", n=6)
    js = tmp_path / "eval.json"
    argv = ["evaluate", str(log), "--model", str(state_dict_file), "--json", str(js), "--quiet"]
    argv += ["--normalize", "x/127.5-1", "--output-unit", "road_wheel_deg"]
    assert main(argv) == 0
    result = json.loads(js.read_text())
    assert result["open_loop"]["frames"] == 6


def test_a_model_file_of_no_known_kind_is_one_line_naming_it(tmp_path, capsys):
    bad = tmp_path / "notes.h5"
    bad.write_bytes(b"not a model at all")
    log = write_drive(tmp_path / "d.mcap", n=2)
    assert main(["evaluate", str(log), "--model", str(bad)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0]
