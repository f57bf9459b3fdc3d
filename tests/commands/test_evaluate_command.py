"""Specification of `pilotnet evaluate`'s trust checks: tables on stdout, every number in --json,
and the shuffled-label model cached where --cache says."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pilotnet.cli import main
from pilotnet.logs.writer import RecordingWriter
from pilotnet.model.checkpoint import save_checkpoint
from pilotnet.model.network import PilotNet
from pilotnet.model.roi import Roi


def drive(path: Path, frames: int = 6) -> Path:
    """A real MCAP log: a white line drifting over grey asphalt, steering following it."""
    with RecordingWriter(path, roi=Roi(0.0, 0.25, 1.0, 0.75)) as w:
        for i in range(frames):
            img = np.full((80, 240, 3), 90, np.uint8)
            img[:20] = (150, 190, 230)
            img[20:, 60 + 15 * i : 66 + 15 * i] = 255
            w.add_frame(i * 100_000_000, img, steering=0.002 * (i - 3))
    return path


@pytest.fixture
def model_file(tmp_path) -> Path:
    import torch

    torch.manual_seed(0)
    return save_checkpoint(tmp_path / "m.pt", PilotNet().eval(), Roi(0.0, 0.25, 1.0, 0.75))


def test_trust_tables_and_every_number_in_the_json(tmp_path, model_file, capsys):
    """--trust-frames 2 with two methods: the table rows print, the JSON holds each measure's
    median, p10, p90 and per-frame values, and the shuffled-label model lands in --cache."""
    log, out, cache = drive(tmp_path / "d.mcap"), tmp_path / "e.json", tmp_path / "cache"
    argv = ["evaluate", str(log), "--model", str(model_file), "--trust-frames", "2"]
    argv += ["--methods", "visualbackprop,gradcam", "--deletion-steps", "4"]
    argv += ["--shuffled-steps", "2", "--cache", str(cache), "--dilation", "10%", "--quiet"]
    assert main([*argv, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "trust checks over 2 frames" in text and "trained now" in text
    assert "| rank correlation with the shuffled-label model's mask |" in text
    trust = json.loads(out.read_text())["trust"]
    assert set(trust["methods"]) == {"visualbackprop", "gradcam"}
    for res in trust["methods"].values():
        assert res["dilation_px"] == [24, 24]  # 10% of the 240-pixel-wide ROI
        for key in (
            "class1_share",
            "deletion_ratio",
            "cascade_rank_last",
            "data_rank",
            "stability",
        ):
            s = res["measures"][key]
            assert {"median", "p10", "p90", "frames", "values"} <= set(s) and len(s["values"]) == 2
    assert trust["shuffled_model"]["cached"] is False
    assert Path(trust["shuffled_model"]["path"]).parent.parent == cache
    assert main([*argv, "--shuffled-steps", "2"]) == 0  # the same settings: from the cache
    assert "(cached)" in capsys.readouterr().out


def test_shuffled_steps_0_skips_the_data_randomisation_rows(tmp_path, model_file, capsys):
    log = drive(tmp_path / "d.mcap")
    argv = ["evaluate", str(log), "--model", str(model_file), "--trust-frames", "1"]
    argv += ["--methods", "gradcam", "--deletion-steps", "2", "--shuffled-steps", "0"]
    argv += ["--json", str(tmp_path / "e.json"), "--quiet"]
    assert main(argv) == 0
    trust = json.loads((tmp_path / "e.json").read_text())["trust"]
    assert "data_rank" not in trust["methods"]["gradcam"]["measures"]
    assert "shuffled-label model" not in capsys.readouterr().out


def test_train_shuffle_labels_writes_a_model_that_says_so(tmp_path, capsys):
    """`pilotnet train --shuffle-labels`: a 2-step run whose checkpoint records the shuffle."""
    from pilotnet.model.checkpoint import load_checkpoint

    log = drive(tmp_path / "d.mcap", frames=12)
    out = tmp_path / "run"
    argv = ["train", str(log), "--steps", "2", "--batch-size", "4", "--augment", "0"]
    assert (
        main([*argv, "--segment-s", "0.5", "--shuffle-labels", "--quiet", "--out", str(out)]) == 0
    )
    assert "shuffled labels" in capsys.readouterr().out
    prov = load_checkpoint(out / "model.pt").provenance
    assert prov["train_config"]["shuffle_labels"] is True


def test_shuffle_labels_does_not_go_with_ship(tmp_path, capsys):
    assert main(["train", "--ship", "--shuffle-labels", "--out", str(tmp_path / "s")]) != 0
    err = capsys.readouterr().err.strip()
    assert "--shuffle-labels" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "s").exists()
