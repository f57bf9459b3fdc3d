"""Specification of `pilotnet train`: one recording is split by time, and `--ship` writes where
--out says, replacing the package's weights only with --replace-shipped (keeping the old file)."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest

import pilotnet.model.checkpoint
import pilotnet.training.shipped as shipped
from pilotnet.cli import main
from pilotnet.logs.writer import RecordingWriter
from pilotnet.model.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[2]
DRIVE = REPO / "recordings" / "roadworld" / "grass-edge.mcap"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_one_recording_trains_with_a_split_by_time(tmp_path, capsys):
    """A single 20 s drive: held-out stretches of it, said in one line; the model is written."""
    out = tmp_path / "run"
    assert (
        main(["train", str(DRIVE), "--steps", "2", "--augment", "0", "--quiet", "--out", str(out)])
        == 0
    )
    text = capsys.readouterr().out
    assert "one recording: validating on whole stretches of 3.98 s" in text, text  # 19.9 s / 5
    assert "(5 groups)" not in text and "validating on" in text
    assert (out / "model.pt").is_file()


def test_a_recording_too_short_to_split_is_one_line(tmp_path, capsys):
    """One frame cannot be split for validation: one line saying why and what to do, exit 1."""
    log = tmp_path / "one.mcap"
    with RecordingWriter(log) as w:
        w.add_frame(0, np.full((90, 160, 3), 100, np.uint8), 0.01)
    code = main(
        [
            "train",
            str(log),
            "--steps",
            "2",
            "--augment",
            "0",
            "--quiet",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, err
    assert f"{log}: one recording" in err[0] and "a validation split needs two" in err[0]
    assert "--val FILE" in err[0]


def test_help_says_how_one_recording_is_split(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "A single recording (without --val) is split by time" in text
    assert "--replace-shipped" in text


TINY = dict(
    train_worlds=2,
    extra_mixed_worlds=0,
    frames_per_world=4,
    shifted_views=0,
    val_worlds=1,
    val_frames_per_world=3,
    road_m=200.0,
    steps=3,
    batch_size=4,
    warmup_steps=1,
    dagger_worlds=0,
)


@pytest.fixture
def tiny_recipe(monkeypatch):
    """`pilotnet train --ship` with a recipe of 3 small worlds and 3 steps."""
    tiny = dataclasses.make_dataclass(
        "TinyRecipe",
        [(k, type(v), dataclasses.field(default=v)) for k, v in TINY.items()],
        bases=(shipped.ShipRecipe,),
        frozen=True,
    )
    monkeypatch.setattr(shipped, "ShipRecipe", tiny)


@pytest.fixture
def fake_shipped(tmp_path, monkeypatch) -> Path:
    """The package's weights file, moved to a temporary folder with the real file's bytes."""
    real = pilotnet.model.checkpoint.SHIPPED_MODEL
    path = tmp_path / "weights" / "pilotnet.pt"
    path.parent.mkdir()
    path.write_bytes(real.read_bytes() if real.is_file() else b"not the shipped model")
    monkeypatch.setattr(pilotnet.model.checkpoint, "SHIPPED_MODEL", path)
    return path


def test_ship_with_out_writes_only_there(tmp_path, tiny_recipe, fake_shipped, capsys):
    """--ship --out DIR: the model is DIR/pilotnet.pt; the shipped file keeps its bytes (and so
    does the real one in the package)."""
    real = REPO / "pilotnet" / "weights" / "pilotnet.pt"
    real_before = sha(real) if real.is_file() else None
    before = sha(fake_shipped)
    out = tmp_path / "ship"
    assert main(["train", "--ship", "--quiet", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert sha(fake_shipped) == before and list(fake_shipped.parent.iterdir()) == [fake_shipped]
    assert (sha(real) if real.is_file() else None) == real_before
    ck = load_checkpoint(out / "pilotnet.pt")
    assert ck.provenance["recipe"]["train_worlds"] == 2
    assert f"the shipped model {fake_shipped} is unchanged" in text
    assert sorted(p.suffix for p in (out / "worlds").iterdir()) == [".npz"] * 3


def test_replace_shipped_keeps_the_old_file_beside_it(tmp_path, tiny_recipe, fake_shipped, capsys):
    before = fake_shipped.read_bytes()
    out = tmp_path / "ship"
    assert main(["train", "--ship", "--replace-shipped", "--quiet", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    backups = sorted(fake_shipped.parent.glob("pilotnet.pt.bak-*"))
    assert len(backups) == 1 and backups[0].read_bytes() == before
    assert fake_shipped.read_bytes() == (out / "pilotnet.pt").read_bytes()
    assert f"replaced the shipped model {fake_shipped}; the old one is kept as {backups[0]}" in text


def test_replace_shipped_without_ship_is_refused(capsys):
    assert main(["train", str(DRIVE), "--replace-shipped"]) == 1
    assert "--replace-shipped goes with --ship" in capsys.readouterr().err


def test_init_fine_tunes_from_a_checkpoint_and_records_it(tmp_path, capsys):
    """--init starts from a model's weights: with lr 0 the trained model is that model exactly,
    and its provenance names the file and its hash."""
    first = tmp_path / "first"
    args = ["train", str(DRIVE), "--steps", "2", "--augment", "0", "--quiet"]
    assert main([*args, "--out", str(first)]) == 0
    start = first / "model.pt"
    tuned = tmp_path / "tuned"
    assert main([*args, "--lr", "1e-30", "--init", str(start), "--out", str(tuned)]) == 0
    a, b = load_checkpoint(start), load_checkpoint(tuned / "model.pt")
    for (k, va), vb in zip(
        a.model.state_dict().items(), b.model.state_dict().values(), strict=True
    ):
        assert (va - vb).abs().max() < 1e-6, k
    assert b.provenance["initialised_from"] == {"file": str(start.resolve()), "sha256": sha(start)}
    # Resuming the tuned run without --init is another run: refused, not silently mixed.
    assert main([*args, "--lr", "1e-30", "--out", str(tuned)]) == 1
    assert "init_from" in capsys.readouterr().err


def test_init_from_a_file_that_is_not_a_checkpoint_is_one_line(tmp_path, capsys):
    bad = tmp_path / "weights.pt"
    bad.write_bytes(b"not a checkpoint")
    out = tmp_path / "o"
    code = main(["train", str(DRIVE), "--steps", "2", "--init", str(bad), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and f"{bad}: not a PilotNet checkpoint" in err[0], err
    assert not out.exists() or not any(out.iterdir())


def test_init_with_ship_is_refused(capsys):
    assert main(["train", "--ship", "--init", "shipped"]) == 1
    assert "--init is not used" in capsys.readouterr().err
