"""Training loop: it learns a steering rule, is deterministic, resumes exactly, writes CSV/PNG/checkpoints."""

from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np
import pytest
import torch

from pilotnet.errors import CheckpointError
from pilotnet.model.checkpoint import load_checkpoint
from pilotnet.model.roi import Roi
from pilotnet.training.samples import SampleSet
from pilotnet.training.train import TrainConfig, batch_indices, lr_at, make_batch, train, validate


def bar_samples(n: int, seed: int, group: int = 0) -> SampleSet:
    """Grey images with one bright vertical bar; the label is the bar's position (a steering rule)."""
    rng = np.random.default_rng(seed)
    x = np.full((n, 3, 66, 200), 60, np.uint8)
    cols = rng.integers(10, 190, n)
    for i, c in enumerate(cols):
        x[i, 0, :, c - 6 : c + 6] = 230
    labels = ((cols - 100) / 90.0 * 0.05).astype(np.float32)  # -0.05 .. 0.05 1/m
    return SampleSet(
        torch.from_numpy(x),
        torch.from_numpy(labels),
        torch.ones(n),
        np.full(n, group),
        [f"g{group}"],
    )


def small_cfg(**kw) -> TrainConfig:
    base = dict(steps=6, batch_size=8, lr=1e-3, warmup_steps=2, eval_every=3, seed=3)
    base.update(kw)
    return TrainConfig(**base)


def test_learns_a_visible_rule_better_than_a_constant(tmp_path):
    """After a short run the validation MSE is far below that of predicting the mean label."""
    tr, va = bar_samples(96, 0), bar_samples(48, 1, group=1)
    cfg = small_cfg(steps=60, batch_size=16, eval_every=60, warmup_steps=5, lr=1e-3)
    res = train(tr, va, tmp_path, cfg, progress=False)
    baseline = float(((va.labels - tr.labels.mean()) ** 2).mean())
    assert res.final["val_loss"] < 0.3 * baseline


def test_same_seed_same_weights_and_resume_is_exact(tmp_path):
    """Training 6 steps at once equals 3 steps, an interruption, and a resume of the other 3."""
    tr, va = bar_samples(24, 0), bar_samples(8, 1, group=1)
    a = train(tr, va, tmp_path / "a", small_cfg(mirror=True), progress=False)
    part = train(tr, va, tmp_path / "b", small_cfg(mirror=True), progress=False, stop_after=3)
    assert part.steps_done == 3 and not (tmp_path / "b" / "model.pt").exists()
    b = train(tr, va, tmp_path / "b", small_cfg(mirror=True), progress=False)
    assert b.resumed_from == 3 and b.steps_done == 6
    for (k, va_), vb in zip(
        a.model.state_dict().items(), b.model.state_dict().values(), strict=True
    ):
        assert torch.equal(va_, vb), k
    assert [r["step"] for r in b.history] == [3, 6]
    assert a.history[-1]["val_loss"] == b.history[-1]["val_loss"]


def test_channels_last_training_is_the_same_run_up_to_float_rounding(tmp_path):
    """The NHWC memory layout (the default, for oneDNN's speed) trains the same network: after 12
    steps its weights are those of an NCHW run to float rounding, and every file it writes holds
    ordinary contiguous (NCHW) tensors."""
    tr, va = bar_samples(48, 0), bar_samples(8, 1, group=1)
    kw = dict(steps=12, mirror=True, photometric=0.2, activation_l1=0.1)
    nhwc = train(tr, va, tmp_path / "nhwc", small_cfg(**kw), progress=False)
    nchw = train(tr, va, tmp_path / "nchw", small_cfg(channels_last=False, **kw), progress=False)
    assert TrainConfig().channels_last
    a, b = nhwc.model.state_dict(), nchw.model.state_dict()
    moved = max(float((a[k] - tr_k).abs().max()) for k, tr_k in b.items())
    assert 0 <= moved < 1e-4
    for name in ("model.pt", "checkpoint.pt"):
        blob = torch.load(tmp_path / "nhwc" / name, weights_only=True)
        for k, v in blob["state_dict"].items():
            assert v.is_contiguous(), (name, k)
    saved = torch.load(tmp_path / "nhwc" / "model.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(saved[k], v) for k, v in a.items())  # the file is this run's model
    assert all(v.is_contiguous() for v in a.values())


def test_init_from_a_network_of_other_layers_is_refused(tmp_path):
    """Fine-tuning needs the same layers: a checkpoint of another shape is a one-line error."""
    from pilotnet.model.network import PilotNetConfig

    tr, va = bar_samples(16, 0), bar_samples(8, 1, group=1)
    train(tr, va, tmp_path / "a", small_cfg(steps=1), progress=False)
    start = tmp_path / "a" / "model.pt"
    cfg = small_cfg(steps=1, init_from=str(start))
    with pytest.raises(CheckpointError, match=r"model\.pt: its network .* is not the one trained"):
        train(
            tr,
            va,
            tmp_path / "b",
            cfg,
            model_config=PilotNetConfig(hidden=(50, 10)),
            progress=False,
        )


def test_different_seed_gives_different_weights(tmp_path):
    """The seed is really used (initialisation and batches)."""
    tr, va = bar_samples(24, 0), bar_samples(8, 1, group=1)
    a = train(tr, va, tmp_path / "a", small_cfg(seed=1), progress=False)
    b = train(tr, va, tmp_path / "b", small_cfg(seed=2), progress=False)
    assert not torch.equal(a.model.head[-1].weight, b.model.head[-1].weight)


def test_output_files(tmp_path):
    """losses.csv has a row per evaluation, losses.png is a PNG, model.pt loads with ROI and provenance."""
    tr, va = bar_samples(24, 0), bar_samples(8, 1, group=1)
    roi = Roi(0.1, 0.4, 0.8, 0.5)
    train(tr, va, tmp_path, small_cfg(), roi=roi, provenance={"data": "bars"}, progress=False)
    with open(tmp_path / "losses.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [3, 6]
    assert all(float(r["val_rmse"]) == pytest.approx(math.sqrt(float(r["val_loss"]))) for r in rows)
    assert (tmp_path / "losses.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ck = load_checkpoint(tmp_path / "model.pt")
    assert ck.roi == roi and ck.provenance["data"] == "bars" and ck.provenance["steps"] == 6
    assert ck.extra == {}  # the shipped file carries no optimizer state
    assert load_checkpoint(tmp_path / "checkpoint.pt").extra["step"] == 6
    assert not list(tmp_path.glob("*.tmp"))


def test_resume_with_other_settings_is_refused(tmp_path):
    """A folder trained with one batch size cannot silently continue with another."""
    tr, va = bar_samples(24, 0), bar_samples(8, 1, group=1)
    train(tr, va, tmp_path, small_cfg(), progress=False, stop_after=3)
    with pytest.raises(CheckpointError, match="batch_size"):
        train(tr, va, tmp_path, small_cfg(batch_size=4), progress=False)


def test_batches_follow_the_weights():
    """Weighted draws: a sample with weight 3 is drawn about 3x as often as one with weight 1."""
    w = torch.tensor([1.0, 3.0, 0.0, 1.0])
    counts = torch.zeros(4)
    for step in range(200):
        counts += torch.bincount(batch_indices(w, 50, seed=0, step=step), minlength=4)
    share = counts / counts.sum()
    assert share[2] == 0
    assert share[1] == pytest.approx(0.6, abs=0.02) and share[0] == pytest.approx(0.2, abs=0.02)
    assert torch.equal(batch_indices(w, 9, 5, 7), batch_indices(w, 9, 5, 7))


def test_mirror_flips_image_and_label():
    """A mirrored sample is the left-right flipped image with the negated label."""
    s = bar_samples(64, 0)
    idx = torch.arange(64)
    x, y = make_batch(s, idx, mirror=True, seed=0, step=0)
    flipped = (y.squeeze(1) != s.labels) | (s.labels == 0)
    assert 10 < int(flipped.sum()) < 54
    for i in range(64):
        ref = s.inputs[i].float()
        if y[i, 0] == -s.labels[i] and s.labels[i] != 0:
            assert torch.equal(x[i], ref.flip(-1))
        else:
            assert torch.equal(x[i], ref)


def test_lr_schedule_by_hand():
    """Warm-up is linear to lr, cosine reaches lr * final fraction at the last step."""
    cfg = TrainConfig(steps=110, lr=1e-3, warmup_steps=10, lr_final_fraction=0.1)
    assert lr_at(0, cfg) == pytest.approx(1e-4)
    assert lr_at(9, cfg) == pytest.approx(1e-3)
    assert lr_at(60, cfg) == pytest.approx(1e-4 + 0.5 * 9e-4)
    assert lr_at(110, cfg) == pytest.approx(1e-4)


def test_validate_by_hand():
    """MAE and RMSE against hand-computed values for a model that always answers 0.01."""

    class Const(torch.nn.Module):
        def forward(self, x):
            return torch.full((len(x), 1), 0.01)

    s = bar_samples(4, 0)
    s.labels[:] = torch.tensor([0.01, 0.02, -0.01, 0.01])
    m = validate(Const(), s)
    assert m["val_mae"] == pytest.approx((0 + 0.01 + 0.02 + 0) / 4)
    assert m["val_rmse"] == pytest.approx(math.sqrt((0.01**2 + 0.02**2) / 4))


def test_output_scale_folds_exactly():
    """Folding 1/64 into the last layer divides every output by 64 exactly; unfolding restores it."""
    from pilotnet.model.network import PilotNet
    from pilotnet.training.train import exported, fold_output_scale

    torch.manual_seed(0)
    m = PilotNet().eval()
    x = torch.rand(3, 3, 66, 200) * 255
    y = m(x)
    e = exported(m, 64.0)
    assert torch.equal(e(x), y / 64.0)  # a power of two: scaling commutes with rounding
    fold_output_scale(e, 64.0)
    assert all(
        torch.equal(a, b)
        for a, b in zip(e.state_dict().values(), m.state_dict().values(), strict=True)
    )


def test_photometric_jitter_changes_light_not_labels():
    """Jitter moves each sample's brightness and colour by a bounded random amount, seeded by step."""
    s = bar_samples(16, 0)
    x0, y0 = make_batch(s, torch.arange(16), mirror=False, seed=0, step=5)
    x1, y1 = make_batch(s, torch.arange(16), mirror=False, seed=0, step=5, photometric=0.2)
    x2, _ = make_batch(s, torch.arange(16), mirror=False, seed=0, step=5, photometric=0.2)
    assert torch.equal(y0, y1) and torch.equal(x1, x2)
    assert x1.min() >= 0 and x1.max() <= 255
    d_uv = (x1[:, 1:] - x0[:, 1:]).mean((2, 3))  # (B, 2) colour shift per sample
    assert d_uv.abs().max() <= 2.0 + 1e-4 and d_uv.abs().max() > 0.1
    # Y: contrast about 128 by at most 20% plus an offset of at most 8 levels.
    bound = 0.2 * (x0[:, 0] - 128).abs() + 8.0 + 1e-3
    assert torch.all((x1[:, 0] - x0[:, 0]).abs() <= bound)


def test_activation_penalty_by_hand():
    """The penalty is the weight times the sum of each layer's mean activation."""
    from pilotnet.training.train import activation_penalty

    maps = [torch.full((2, 3, 4, 5), 2.0), torch.tensor([[[[0.0, 4.0]]]])]  # means 2 and 2
    assert float(activation_penalty(maps, 0.5)) == pytest.approx(0.5 * (2.0 + 2.0))


def test_activation_penalty_makes_feature_maps_sparser_and_still_learns(tmp_path):
    """Same data and seed: with the penalty the conv layers fire less and the rule is still learnt."""
    tr, va = bar_samples(96, 0), bar_samples(48, 1, group=1)
    kw = dict(steps=60, batch_size=16, eval_every=60, warmup_steps=5, lr=1e-3)
    plain = train(tr, va, tmp_path / "plain", small_cfg(**kw), progress=False)
    sparse = train(tr, va, tmp_path / "l1", small_cfg(activation_l1=0.01, **kw), progress=False)

    def mean_activation(model) -> float:
        with torch.no_grad():
            _, maps = model.eval().forward_with_features(va.inputs.float())
        return float(sum(a.mean() for a in maps))

    assert mean_activation(sparse.model) < 0.5 * mean_activation(plain.model)
    baseline = float(((va.labels - tr.labels.mean()) ** 2).mean())
    assert sparse.final["val_loss"] < 0.3 * baseline


def test_silent_layers_finds_a_layer_that_never_fires():
    """An untrained PilotNet fires in every layer; zero weights and a negative bias silence one."""
    from pilotnet.model.network import PilotNet
    from pilotnet.training.train import silent_layers

    torch.manual_seed(0)
    m = PilotNet()
    x = bar_samples(8, 0).inputs
    assert silent_layers(m, x) == []
    conv3 = [layer for layer in m.features if isinstance(layer, torch.nn.Conv2d)][2]
    with torch.no_grad():
        conv3.weight.zero_()
        conv3.bias.fill_(-1.0)
    found = silent_layers(m, x, batch_size=3)
    assert 3 in found and 1 not in found and 2 not in found


def test_too_strong_a_penalty_is_reported_as_silent_layers(tmp_path):
    """A penalty that kills the feature maps shows in the result; a plain run has none."""
    tr, va = bar_samples(48, 0), bar_samples(16, 1, group=1)
    kw = dict(steps=150, batch_size=16, eval_every=150, warmup_steps=5, lr=1e-3)
    assert train(tr, va, tmp_path / "a", small_cfg(**kw), progress=False).silent_layers == []
    dead = train(tr, va, tmp_path / "b", small_cfg(activation_l1=5.0, **kw), progress=False)
    assert dead.silent_layers, "a weight of 5 should silence the conv stack"


def test_shuffled_labels_are_a_seeded_permutation_of_the_same_frames():
    """Inputs untouched, the same labels in another order (weights move with them), the same
    order for the same seed and another for another seed."""
    from pilotnet.training.train import shuffled_labels

    n = 50
    labels = torch.linspace(-0.05, 0.05, n)
    s = SampleSet(
        torch.randint(0, 255, (n, 3, 66, 200), dtype=torch.uint8),
        labels,
        labels.abs() * 10 + 1,
        np.zeros(n, np.int64),
        ["g"],
    )
    a, b, c = shuffled_labels(s, 0), shuffled_labels(s, 0), shuffled_labels(s, 1)
    assert a.inputs is s.inputs
    assert sorted(a.labels.tolist()) == sorted(labels.tolist())
    assert not torch.equal(a.labels, labels) and torch.equal(a.labels, b.labels)
    assert not torch.equal(a.labels, c.labels)
    torch.testing.assert_close(a.weights, a.labels.abs() * 10 + 1)


def test_a_shuffled_label_run_says_so_in_its_checkpoint_and_cannot_resume_a_real_one(tmp_path):
    """train_config records shuffle_labels; resuming a real run with it set is refused."""
    n = 40
    g = torch.Generator().manual_seed(0)
    s = SampleSet(
        torch.randint(0, 255, (n, 3, 66, 200), dtype=torch.uint8, generator=g),
        torch.rand(n, generator=g) * 0.02 - 0.01,
        torch.ones(n),
        np.zeros(n, np.int64),
        ["g"],
    )
    cfg = TrainConfig(steps=2, batch_size=4, warmup_steps=1, eval_every=2, shuffle_labels=True)
    train(s, s, tmp_path / "shuffled", cfg, progress=False)
    saved = load_checkpoint(tmp_path / "shuffled" / "model.pt").provenance["train_config"]
    assert saved["shuffle_labels"] is True
    real = TrainConfig(steps=4, batch_size=4, warmup_steps=1, eval_every=2)
    train(s, s, tmp_path / "real", real, progress=False, stop_after=2)
    with pytest.raises(CheckpointError, match="shuffle_labels"):
        train(
            s, s, tmp_path / "real", dataclasses.replace(real, shuffle_labels=True), progress=False
        )


def test_train_keeps_freed_memory_for_its_steps_unless_told_not_to(tmp_path, monkeypatch):
    """`train` sets the C allocator once its data is in, with the threshold it is given; None
    leaves the allocator alone (the benchmark compares settings that way)."""
    import pilotnet.training.train as training

    calls: list[int] = []
    monkeypatch.setattr(training, "keep_freed_memory", lambda t: calls.append(t) or True)
    tr, va = bar_samples(16, 0), bar_samples(8, 1, group=1)
    train(tr, va, tmp_path / "a", small_cfg(steps=2), progress=False)
    assert calls == [training.TRAIN_TRIM_THRESHOLD]
    train(tr, va, tmp_path / "b", small_cfg(steps=2), progress=False, trim_threshold=None)
    assert calls == [training.TRAIN_TRIM_THRESHOLD]


_TRAIN_AND_HASH = """
import hashlib, sys, tempfile
sys.path.insert(0, sys.argv[2])
from test_train import bar_samples, small_cfg
from pilotnet.training.train import train
trim = None if sys.argv[1] == "none" else int(sys.argv[1])
with tempfile.TemporaryDirectory() as out:
    res = train(bar_samples(64, 0), bar_samples(16, 1, group=1), out,
                small_cfg(steps=20, batch_size=32, mirror=True, photometric=0.2,
                          activation_l1=0.3), progress=False, trim_threshold=trim)
h = hashlib.sha256()
for v in res.model.state_dict().values():
    h.update(v.numpy().tobytes())
print(h.hexdigest())
"""


def test_the_allocator_setting_moves_memory_never_a_weight():
    """The same run in two fresh processes, with glibc's defaults and with freed memory kept,
    ends with the same weights bit for bit (the setting is process-wide: hence the processes)."""
    import subprocess
    import sys
    from pathlib import Path

    here = str(Path(__file__).parent)
    digests = [
        subprocess.run(
            [sys.executable, "-c", _TRAIN_AND_HASH, trim, here],
            check=True, capture_output=True, text=True, timeout=300,
        ).stdout.split()[-1]
        for trim in ("none", str(256 * 2**20))
    ]  # fmt: skip
    assert digests[0] == digests[1]
