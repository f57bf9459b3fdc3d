"""The training loop: Adam on the MSE of 1/r, seeded, resumable, with a loss CSV and a loss-curve PNG.

Every step draws its batch from a generator seeded with (seed, step), so a run interrupted at any
checkpoint and resumed gives the same weights as an uninterrupted one. The output folder holds:

    checkpoint.pt  latest state (weights + optimizer + step + loss history in `extra`), atomic
    model.pt       final weights only, the file to ship or pass as --model
    losses.csv     step, train_loss, val_loss, val_mae, val_rmse, lr, elapsed_s
    losses.png     the loss curves

`TrainConfig.shuffle_labels` trains on the same frames with their labels permuted (seeded): the
model of Adebayo et al.'s data-randomisation test, which can only memorise, never learn to steer
(`pilotnet.explain.sanity.data_randomisation`). Validation keeps the true labels.
"""

from __future__ import annotations

import copy
import csv
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm

from pilotnet.allocator import keep_freed_memory
from pilotnet.atomic import write_atomically
from pilotnet.errors import CheckpointError
from pilotnet.model.checkpoint import load_checkpoint, save_checkpoint
from pilotnet.model.network import PilotNet, PilotNetConfig
from pilotnet.model.roi import Roi
from pilotnet.training.samples import SampleSet

# Free memory the C allocator keeps at its heap's top between steps: a step's activations and
# gradients come to more than the explorer's 64 MB (benchmarks/bench_train.py).
TRAIN_TRIM_THRESHOLD = 256 * 2**20

CSV_FIELDS = ["step", "train_loss", "val_loss", "val_mae", "val_rmse", "lr", "elapsed_s"]


@dataclass
class TrainConfig:
    """Hyper-parameters of one run; stored in the checkpoint so a resume can check it matches."""

    steps: int = 3000  # optimizer steps
    batch_size: int = 64
    lr: float = 1e-3  # Adam, cosine-decayed to lr * lr_final_fraction
    lr_final_fraction: float = 0.05
    warmup_steps: int = 100  # linear warm-up: the first batches' huge gradients do not wreck Adam
    weight_decay: float = 0.0
    # Weight of the activation penalty (see `activation_penalty`): 0 trains on the fit loss alone.
    activation_l1: float = 0.0
    mirror: bool = False  # random horizontal flips with the label negated (doubles the data)
    photometric: float = 0.0  # brightness/contrast/colour jitter strength (0.2: Y gain +-20%)
    seed: int = 0
    eval_every: int = 200  # steps between validation passes (and CSV rows)
    checkpoint_every_s: float = 60.0  # wall time between checkpoints
    label_scale: float = 64.0  # the network trains on 1/r * scale (see `fold_output_scale`)
    shuffle_labels: bool = False  # permute the training labels (data-randomisation test)
    # Train with the conv tensors in channels-last (NHWC) memory: oneDNN's CPU convolutions work
    # in that layout, and fed NCHW they reorder every tensor on every call, forward and backward
    # (benchmarks/bench_train.py). The same network and arithmetic up to float rounding; the
    # files written hold ordinary contiguous tensors either way.
    channels_last: bool = True
    # Start from this PilotNet checkpoint's weights instead of a random initialisation
    # (fine-tuning; "" for none). A resume checks it like the other settings.
    init_from: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrainResult:
    """What a run produced: the model, its files and the loss history (a list of CSV rows)."""

    model: PilotNet
    out_dir: Path
    history: list[dict] = field(default_factory=list)
    steps_done: int = 0
    resumed_from: int = 0  # step the run resumed at (0: started fresh)
    seconds: float = 0.0
    silent_layers: list[int] = field(default_factory=list)  # see `silent_layers`

    @property
    def final(self) -> dict:
        return self.history[-1] if self.history else {}


def shuffled_labels(samples: SampleSet, seed: int) -> SampleSet:
    """The same frames with their labels (and the curve weights that go with them) permuted by a
    generator seeded with `seed`: every frame keeps a label, none its own but by chance."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + 31_337)
    perm = torch.randperm(len(samples), generator=g)
    return SampleSet(
        samples.inputs,
        samples.labels[perm],
        samples.weights[perm],
        samples.groups,
        list(samples.group_names),
        samples.views,
    )


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine decay from lr to lr * lr_final_fraction at the last step."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(1, cfg.steps - cfg.warmup_steps)
    progress = min(1.0, (step - cfg.warmup_steps) / span)
    lo = cfg.lr * cfg.lr_final_fraction
    return lo + 0.5 * (cfg.lr - lo) * (1 + math.cos(math.pi * progress))


def batch_indices(weights: torch.Tensor, batch_size: int, seed: int, step: int) -> torch.Tensor:
    """The batch of a step: weighted draws with replacement from a generator seeded by (seed, step)."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + step)
    return torch.multinomial(weights, batch_size, replacement=True, generator=g)


def make_batch(
    samples: SampleSet,
    idx: torch.Tensor,
    mirror: bool,
    seed: int,
    step: int,
    photometric: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(x (B, 3, 66, 200) float, y (B, 1) 1/m) for the given indices, optionally flipped and
    with random brightness, contrast and colour (labels unchanged: light does not steer)."""
    x = samples.inputs[idx].float()  # (B, 3, 66, 200)
    y = samples.labels[idx].float().unsqueeze(1)  # (B, 1)
    if mirror:
        g = torch.Generator().manual_seed(seed * 1_000_003 + step + 7_919)
        flip = torch.rand(len(idx), generator=g) < 0.5  # (B,)
        x[flip] = x[flip].flip(-1)
        y[flip] = -y[flip]
    if photometric > 0:
        g = torch.Generator().manual_seed(seed * 1_000_003 + step + 104_729)
        u = torch.rand(len(idx), 4, generator=g) * 2 - 1  # (B, 4) in -1..1
        gain = (1 + photometric * u[:, 0]).view(-1, 1, 1)  # contrast of Y around mid-grey
        x[:, 0] = (x[:, 0] - 128) * gain + 128 + 40 * photometric * u[:, 1].view(-1, 1, 1)
        x[:, 1:] += 10 * photometric * u[:, 2:].view(-1, 2, 1, 1)  # colour cast on U, V
        x.clamp_(0, 255)
    return x, y


@torch.no_grad()
def predict(model: nn.Module, inputs: torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """Model outputs (N,) for uint8 or float inputs (N, 3, 66, 200), in batches."""
    was_training = model.training
    model.eval()
    out = [
        model(inputs[i : i + batch_size].float()).squeeze(1)
        for i in range(0, len(inputs), batch_size)
    ]
    model.train(was_training)
    return torch.cat(out) if out else torch.zeros(0)


@torch.no_grad()
def silent_layers(model: PilotNet, inputs: torch.Tensor, batch_size: int = 256) -> list[int]:
    """Conv layers (1 = lowest) whose ReLU output is 0 everywhere on every input.

    A silent layer makes the output constant: what too strong an activation penalty does. It is
    data-dependent: the weight that suits the road world (0.2) silenced three of the five layers
    on the Udacity log.
    """
    was_training = model.training
    model.eval()
    fired: torch.Tensor | None = None
    for i in range(0, len(inputs), batch_size):
        _, peaks = model.forward_with_features(
            inputs[i : i + batch_size].float(), keep=lambda a: a.amax()
        )
        now = torch.stack(peaks) > 0  # (5,) did the layer fire anywhere in this batch
        fired = now if fired is None else fired | now
    model.train(was_training)
    return [] if fired is None else [k + 1 for k, f in enumerate(fired.tolist()) if not f]


def fold_output_scale(model: PilotNet, factor: float) -> PilotNet:
    """Multiply the network's output by `factor` exactly, by scaling the last linear layer in place.

    Training targets are 1/r * label_scale (std ~0.5 instead of ~0.01): Adam's steps are about lr
    in parameter units whatever the loss scale, so with raw 1/r targets the last layers overshoot
    the tiny outputs and kill ReLUs. Saved checkpoints fold 1/label_scale back into the last layer
    (a power of two, so folding and unfolding are exact), so every file predicts 1/r in 1/m.
    """
    last = model.head[-1]
    assert isinstance(last, nn.Linear)
    with torch.no_grad():
        last.weight.mul_(factor)
        last.bias.mul_(factor)
    return model


def in_memory_format(model: PilotNet, fmt: torch.memory_format) -> PilotNet:
    """`model` with its conv weights laid out in `fmt` in place (`Module.to(memory_format=)`)."""
    for p in model.parameters():
        if p.dim() == 4:  # (out, in, kh, kw) conv kernels
            p.data = p.data.contiguous(memory_format=fmt)
    return model


def exported(model: PilotNet, scale: float) -> PilotNet:
    """A copy of a model in training units that predicts 1/r in 1/m, in eval mode."""
    out = in_memory_format(copy.deepcopy(model), torch.contiguous_format)  # files hold NCHW
    return fold_output_scale(out, 1.0 / scale).eval()


def validate(model: nn.Module, samples: SampleSet, scale: float = 1.0) -> dict:
    """MSE, MAE and RMSE of 1/r on a sample set (unweighted: every validation frame counts once).

    `scale`: the model's outputs are 1/r * scale (a model in training units).
    """
    if len(samples) == 0:
        return {"val_loss": float("nan"), "val_mae": float("nan"), "val_rmse": float("nan")}
    err = predict(model, samples.inputs) / scale - samples.labels
    mse = float((err**2).mean())
    return {"val_loss": mse, "val_mae": float(err.abs().mean()), "val_rmse": math.sqrt(mse)}


def write_csv(path: Path, history: list[dict]) -> None:
    """The loss history as CSV, written atomically."""

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            w.writeheader()
            for row in history:
                w.writerow({k: row.get(k, "") for k in CSV_FIELDS})

    write_atomically(path, write)


def plot_losses(path: Path, history: list[dict]) -> None:
    """Training and validation loss (log scale) against step, as a PNG, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [r["step"] for r in history]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(steps, [r["train_loss"] for r in history], label="train MSE (1/m)²")
    ax.plot(steps, [r["val_loss"] for r in history], label="validation MSE (1/m)²")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("MSE of 1/r")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        write_atomically(path, lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        plt.close(fig)


def activation_penalty(maps: list[torch.Tensor], weight: float) -> torch.Tensor:
    """`weight` x the sum over conv layers of the mean activation after ReLU (an L1 penalty).

    Why: VisualBackProp multiplies the channel-averaged maps of all five layers, so whatever a
    layer fires on, useful or not, shows in the mask. Without the penalty the shipped model's
    lower layers fired on the lawn texture beside the road and VisualBackProp put 3.9x its area
    share there (shift test Class 1 / Class 2 about 0.7 / 0.3). The penalty leaves the network
    only the activations that pay for themselves in the fit; with weight 0.2 the same data gave
    masks on lane markings and road edges and a shift test of about 0.9 / 0.1 (`ShipRecipe`).
    Each layer's mean counts the same, whatever its size. Too strong a weight silences layers
    (`silent_layers`).
    """
    # Summed in order from a zero tensor: the same arithmetic as the shipped recipe's plain sum.
    return weight * sum(
        (a.mean() for a in maps), torch.zeros(())
    )  # maps: (B, 24, 31, 98) ... (B, 64, 1, 18)


@dataclass
class _Run:
    """The state of one training run between steps: what a checkpoint saves and restores."""

    model: PilotNet
    opt: torch.optim.Optimizer
    cfg: TrainConfig
    out: Path
    roi: Roi
    prov: dict
    step: int = 0
    history: list[dict] = field(default_factory=list)
    elapsed_before: float = 0.0  # seconds spent before a resume
    t0: float = field(default_factory=time.monotonic)

    def elapsed(self) -> float:
        return self.elapsed_before + time.monotonic() - self.t0

    def save(self, path: Path, with_state: bool) -> None:
        cfg, extra = self.cfg, {}
        if with_state:
            extra = {
                "optimizer": self.opt.state_dict(),
                "step": self.step,
                "train_config": cfg.to_dict(),
                "history": self.history,
                "elapsed_s": self.elapsed(),
            }
        p = {**self.prov, "steps": self.step, "train_config": cfg.to_dict()}
        if self.history:
            p["final_val"] = {k: self.history[-1][k] for k in ("val_loss", "val_mae", "val_rmse")}
        save_checkpoint(path, exported(self.model, cfg.label_scale), self.roi, p, extra)


def _start(
    train_set: SampleSet,
    val_set: SampleSet,
    out: Path,
    cfg: TrainConfig,
    roi: Roi,
    provenance: dict | None,
    model_config: PilotNetConfig | None,
    resume: bool,
) -> tuple[_Run, int]:
    """A fresh run, or the one in out/checkpoint.pt; and the step it starts at."""
    torch.manual_seed(cfg.seed)
    model = PilotNet(model_config)
    if cfg.channels_last:
        in_memory_format(model, torch.channels_last)  # before the optimizer sees it
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    prov = {"train_samples": len(train_set), "val_samples": len(val_set), **(provenance or {})}
    run = _Run(model, opt, cfg, out, roi, prov)
    ckpt_path = out / "checkpoint.pt"
    if resume and ckpt_path.exists():
        run.step, run.history, run.elapsed_before = _restore(ckpt_path, model, opt, cfg)
        fold_output_scale(
            model, cfg.label_scale
        )  # the file holds 1/m weights; train in scaled units
    elif cfg.init_from:
        _initialise_from(model, Path(cfg.init_from))
        fold_output_scale(model, cfg.label_scale)  # 1/m weights, like a resume's
    return run, run.step


def _initialise_from(model: PilotNet, path: Path) -> None:
    """Copy a PilotNet checkpoint's weights into `model`; CheckpointError if its layers differ."""
    start = load_checkpoint(path).model
    if start.config != model.config:
        raise CheckpointError(
            f"{path}: its network ({start.config}) is not the one trained here ({model.config}); "
            "cannot start from it"
        )
    model.load_state_dict(start.state_dict())


def _step(run: _Run, train_set: SampleSet, weights: torch.Tensor, loss_fn: nn.Module) -> float:
    """One optimizer step; returns the fit loss in (1/m)^2."""
    cfg, model, opt, step = run.cfg, run.model, run.opt, run.step
    for group in opt.param_groups:
        group["lr"] = lr_at(step, cfg)
    idx = batch_indices(weights, cfg.batch_size, cfg.seed, step)
    x, y = make_batch(train_set, idx, cfg.mirror, cfg.seed, step, cfg.photometric)
    if cfg.channels_last:
        x = x.contiguous(memory_format=torch.channels_last)  # (B, 3, 66, 200), NHWC in memory
    if cfg.activation_l1 > 0:
        pred, maps = model.forward_with_features(x)
        penalty = activation_penalty(maps, cfg.activation_l1)
    else:
        pred, penalty = model(x), torch.zeros(())
    loss = loss_fn(pred, y * cfg.label_scale)  # (B, 1) in training units
    opt.zero_grad(set_to_none=True)
    (loss + penalty).backward()
    opt.step()
    run.step += 1
    return float(loss.detach()) / cfg.label_scale**2


def _evaluate(run: _Run, val_set: SampleSet, train_loss: float) -> dict:
    """A CSV row at the current step: the running train loss and the validation scores."""
    row = {
        "step": run.step,
        "train_loss": train_loss,
        **validate(run.model, val_set, run.cfg.label_scale),
        "lr": lr_at(run.step - 1, run.cfg),
        "elapsed_s": round(run.elapsed(), 2),
    }
    run.history.append(row)
    write_csv(run.out / "losses.csv", run.history)
    return row


def _loop(
    run: _Run,
    train_set: SampleSet,
    val_set: SampleSet,
    end: int,
    bar: tqdm,
    on_eval: Callable[[dict], None] | None,
) -> None:
    """Steps up to `end`, a validation row every eval_every steps, a checkpoint every
    checkpoint_every_s seconds."""
    cfg = run.cfg
    ckpt_path = run.out / "checkpoint.pt"
    last_save = run.t0
    weights = train_set.weights.double()
    running, n_running = 0.0, 0
    loss_fn = nn.MSELoss()
    run.model.train()
    while run.step < end:
        running += _step(run, train_set, weights, loss_fn)
        n_running += 1
        bar.update(1)
        if run.step % cfg.eval_every == 0 or run.step == cfg.steps:
            row = _evaluate(run, val_set, running / n_running)
            running, n_running = 0.0, 0
            bar.set_postfix(train=f"{row['train_loss']:.2e}", val_mae=f"{row['val_mae']:.4f}")
            if on_eval:
                on_eval(row)
        if time.monotonic() - last_save > cfg.checkpoint_every_s:
            run.save(ckpt_path, True)
            last_save = time.monotonic()


def train(
    train_set: SampleSet,
    val_set: SampleSet,
    out_dir: str | os.PathLike,
    config: TrainConfig | None = None,
    roi: Roi | None = None,
    provenance: dict | None = None,
    model_config: PilotNetConfig | None = None,
    resume: bool = True,
    progress: bool = True,
    stop_after: int | None = None,
    on_eval: Callable[[dict], None] | None = None,
    trim_threshold: int | None = TRAIN_TRIM_THRESHOLD,
) -> TrainResult:
    """Train PilotNet on preprocessed samples; resume from out_dir/checkpoint.pt when it exists.

    `stop_after` ends the run early at that step (with a checkpoint), as an interruption would.
    `trim_threshold` has the C allocator keep that much freed memory for the next step
    (`pilotnet.allocator.keep_freed_memory`, process-wide, from here on; None leaves it as it is).
    It moves memory, never a number: the weights are the same either way.
    """
    cfg = config or TrainConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    if len(train_set) == 0:
        raise ValueError("no training samples")
    if cfg.shuffle_labels:
        train_set = shuffled_labels(train_set, cfg.seed)
    run, resumed_from = _start(
        train_set, val_set, out, cfg, roi or Roi(), provenance, model_config, resume
    )
    if trim_threshold is not None:
        # Only now: set while the caller still read its data, the small arrays that data came in
        # would have stayed in the heap after they were joined (a rebuild's peak memory rose
        # from 6.4 to 8.2 GB). A step's buffers then come back from the heap, not new pages.
        keep_freed_memory(trim_threshold)
    run.t0 = time.monotonic()
    end = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    bar = tqdm(total=cfg.steps, initial=run.step, disable=not progress, desc="train", unit="step")
    try:
        _loop(run, train_set, val_set, end, bar, on_eval)
    except KeyboardInterrupt:
        run.save(ckpt_path, True)  # resumable: the next run with the same folder picks up from here
        raise
    finally:
        bar.close()
    run.save(ckpt_path, True)
    if run.history:
        write_csv(out / "losses.csv", run.history)
        plot_losses(out / "losses.png", run.history)
    if run.step >= cfg.steps:
        run.save(out / "model.pt", False)
    final = exported(run.model, cfg.label_scale)
    check = val_set.inputs if len(val_set) else train_set.inputs[: cfg.batch_size * 4]
    silent = silent_layers(final, check)
    return TrainResult(final, out, run.history, run.step, resumed_from, run.elapsed(), silent)


def _restore(path: Path, model: PilotNet, opt: torch.optim.Optimizer, cfg: TrainConfig):
    """Load weights, optimizer, step and history from a checkpoint written by `train`."""
    ckpt = load_checkpoint(path)
    extra = ckpt.extra
    if "optimizer" not in extra or "step" not in extra:
        raise CheckpointError(f"{path}: has no training state to resume from")
    saved = extra.get("train_config", {})
    for key in (
        "batch_size", "seed", "lr", "steps", "mirror", "label_scale", "shuffle_labels", "init_from"
    ):  # fmt: skip
        if key in saved and saved[key] != getattr(cfg, key):
            raise CheckpointError(
                f"{path}: was trained with {key}={saved[key]!r}, not {getattr(cfg, key)!r}; "
                "use another --out folder or the same settings"
            )
    model.load_state_dict(ckpt.model.state_dict())
    opt.load_state_dict(extra["optimizer"])
    return int(extra["step"]), list(extra.get("history", [])), float(extra.get("elapsed_s", 0.0))
