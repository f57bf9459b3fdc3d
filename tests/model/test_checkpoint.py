"""Checkpoints: one file rebuilds the model with its ROI; wrong files get a one-line error naming them."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from pilotnet import CheckpointError, PilotNet, Roi, load_model, save_checkpoint
from pilotnet.model.checkpoint import load_checkpoint


def test_round_trip_gives_the_same_outputs_roi_and_provenance(tmp_path):
    """Saved weights, ROI and provenance come back; the loaded model is in eval mode."""
    torch.manual_seed(0)
    model = PilotNet()
    roi = Roi(0.05, 0.4, 0.9, 0.45)
    path = save_checkpoint(tmp_path / "m.pt", model, roi, {"data": "unit test", "steps": 3})
    loaded = load_model(path)
    assert not loaded.training
    x = torch.rand(2, 3, 66, 200) * 255
    torch.testing.assert_close(loaded(x), model.eval()(x))
    assert loaded.roi == roi
    ckpt = load_checkpoint(path)
    assert ckpt.provenance["steps"] == 3 and "date" in ckpt.provenance
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]  # no temporary file left behind


def test_garbage_file_names_the_file(tmp_path):
    """A text file is 'not a PilotNet checkpoint', with the path in the message."""
    bad = tmp_path / "notes.pt"
    bad.write_text("hello")
    with pytest.raises(CheckpointError, match="notes.pt: not a PilotNet checkpoint"):
        load_model(bad)


def test_a_bare_state_dict_is_not_a_checkpoint(tmp_path):
    """A plain torch.save(state_dict) lacks the header (and so the ROI): refused clearly."""
    path = tmp_path / "weights.pt"
    torch.save(PilotNet().state_dict(), path)
    with pytest.raises(CheckpointError, match="no 'pilotnet-checkpoint' header"):
        load_model(path)


def test_weights_of_another_architecture_are_refused(tmp_path):
    """The common 1164-unit variant does not load into PilotNet: the mismatch is named."""
    model = PilotNet()
    model.head[1] = nn.Linear(1152, 1164)  # the '1164 neurons' port
    path = save_checkpoint(tmp_path / "variant.pt", model, Roi())
    with pytest.raises(CheckpointError, match="variant.pt: weights do not fit"):
        load_model(path)


def test_missing_file_and_missing_shipped_model_are_clear(tmp_path, monkeypatch):
    """A bad path names the file; a missing shipped model says how to get one."""
    with pytest.raises(CheckpointError, match="no such file"):
        load_model(tmp_path / "nope.pt")
    import pilotnet.model.checkpoint as ck

    monkeypatch.setattr(ck, "SHIPPED_MODEL", tmp_path / "pilotnet.pt")
    with pytest.raises(CheckpointError, match="shipped model is missing"):
        ck.load_checkpoint(None)


def test_a_failed_save_keeps_the_existing_file(tmp_path, monkeypatch):
    """If writing fails half-way, the previous checkpoint is still there, unchanged."""
    path = save_checkpoint(tmp_path / "m.pt", PilotNet(), Roi())
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError):
        save_checkpoint(path, PilotNet(), Roi())
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.pt"]


def test_a_saved_checkpoint_has_ordinary_permissions(tmp_path):
    """The temporary file's 0600 does not leak into the result: others may read a checkpoint."""
    import os

    path = save_checkpoint(tmp_path / "m.pt", PilotNet(), Roi())
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_untrained_model_is_seeded_and_leaves_the_global_rng_alone():
    """'--model untrained' gives the same weights every time and does not reseed the caller."""
    from pilotnet.model.checkpoint import UNTRAINED, resolve_model

    torch.manual_seed(123)
    expected_next = torch.rand(1)
    torch.manual_seed(123)
    a, label, _ = resolve_model(UNTRAINED)
    b, _, _ = resolve_model(UNTRAINED)
    assert torch.equal(torch.rand(1), expected_next)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert "untrained" in label and a.roi == Roi()
