"""Rebuild the shipped model from nothing: render road-world drives, train, write the weights.

`pilotnet train --ship` runs `rebuild_shipped`: training worlds use seeds 0..N-1 (every scenario
in turn, then extra mixed-random worlds), validation worlds seeds 500.., and everything evaluated
afterwards seeds >= 1000, so the evaluation roads are never seen in training. Samples are
rendered at 640x360 like the recordings and passed through JPEG as the recordings store them.
Data generation uses `workers` processes; training is the ordinary loop of `pilotnet.training.train`,
resumable from OUT/checkpoint.pt. Everything is written under OUT (the finished model as
OUT/pilotnet.pt); the package's own weights are replaced only when asked (`replace_shipped`), and
the old file is kept beside them. Each world's samples are cached in OUT/worlds as plain arrays
(.npz, read without pickle): a cache file someone else shared cannot run code.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import shutil
import sys
import time
import zipfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from pilotnet.atomic import write_atomically
from pilotnet.errors import PilotNetError
from pilotnet.model import checkpoint as _checkpoint
from pilotnet.model.checkpoint import load_checkpoint, save_checkpoint
from pilotnet.training.augment import AugmentRange
from pilotnet.training.samples import SampleSet, concat, curve_weights
from pilotnet.training.train import TrainConfig, train

if TYPE_CHECKING:
    from pilotnet.sim.world import World

VAL_SEED_OFFSET = 500
DAGGER_SEED_OFFSET = 200  # DAgger worlds: seeds 200..499, training seeds the base worlds never use


@dataclass(frozen=True)
class ShipRecipe:
    """How much road-world data the shipped model sees and how long it trains."""

    train_worlds: int = 120  # seeds 0..119, scenarios in turn
    # Seeds 120.. of mixed-random only: the broadest scenario (lane count, which lane, markings,
    # edges all vary), where rare combinations (the middle of three lanes) were driven worst.
    extra_mixed_worlds: int = 40
    frames_per_world: int = 100  # from the 10 fps drive, spread over the whole road
    shifted_views: int = 3  # extra views per frame from shifted/rotated poses
    # Their range (uniform in +-). 1.5 m and 9 degrees, to cover the 7 degrees of heading error
    # that drifts had built up at the 1 m intervention line, left the network dead from step 200
    # (pilotnet/weights/README.md).
    view_shift_m: float = 1.0
    view_yaw_deg: float = 6.0
    val_worlds: int = 12
    val_frames_per_world: int = 30
    road_m: float = 800.0
    render_width: int = 640  # the recordings' size: no gap between training and use
    render_height: int = 360
    steps: int = 4000
    batch_size: int = 64
    lr: float = 1e-3
    warmup_steps: int = 100  # TrainConfig's linear warm-up
    mirror: bool = True  # flipped views with negated labels: a left curve teaches a right one
    photometric: float = 0.2  # brightness / contrast / colour jitter
    curve_max_ratio: float = 4.0
    # L1 penalty on the conv activations (`pilotnet.train.activation_penalty`). 0.2 was chosen
    # on the validation drives among 0, 0.02, 0.05, 0.1 and 0.2 without DAgger; with DAgger's
    # frames in the data 0.2 put 0.24 of VisualBackProp's area share on the sky (target < 0.2),
    # 0.3 puts 0.06 there. The tables: pilotnet/weights/README.md.
    activation_l1: float = 0.3
    # DAgger: after `dagger_after_steps` steps, the half-trained model drives `dagger_worlds`
    # more training worlds (seeds 200.., `dagger_scenarios` in turn) in closed loop, and every
    # `dagger_every`-th frame it sees joins the training set, labelled with the driver's return
    # to the lane centre from the state it drove into; training then goes on to `steps`. The
    # scenarios are the unmarked ones, where random draws of roads found the model drifting:
    # nothing but the edges says where the lane is there. 0 worlds turns it off.
    dagger_worlds: int = 24
    dagger_after_steps: int = 3000
    dagger_every: int = 2
    dagger_scenarios: tuple[str, ...] = (
        "no-markings-parked-cars",
        "construction-roadside",
        "mixed-random",
        "grass-edge",
    )
    # The share of DAgger worlds driven at dusk instead of their drawn light (a quarter of all
    # worlds are dusk already): the drifts left of the lane that DAgger alone did not cure were
    # at dusk, where the parked cars and trees throw long shadows across it.
    dagger_dusk_share: float = 0.5

    def to_dict(self) -> dict:
        return asdict(self)


def _world_job(args: tuple) -> SampleSet:
    """One world's samples (runs in a worker process)."""
    import torch

    from pilotnet.sim.camera import Camera
    from pilotnet.sim.scenarios import make_world
    from pilotnet.training.simdrives import world_samples

    torch.set_num_threads(1)  # one process per core: threads inside would only contend
    scenario, seed, frames, views, road_m, w, h, shift_m, yaw_deg = args
    world = make_world(scenario, seed, road_m)
    cam = Camera(width=w, height=h)
    roi = Camera().default_roi()
    views_range = AugmentRange(max_shift_m=shift_m, max_yaw_rad=math.radians(yaw_deg))
    return world_samples(
        world, cam, roi, seed=seed, shifted_views=views, augment=views_range, max_frames=frames
    )


def _jobs(r: ShipRecipe) -> list[tuple]:
    """One job per world: (scenario, seed, frames, views, road_m, width, height, view shift m,
    view yaw degrees); training worlds first, then validation worlds."""
    from pilotnet.training.simdrives import TRAIN_SCENARIOS

    size = (r.road_m, r.render_width, r.render_height, r.view_shift_m, r.view_yaw_deg)
    train = [(TRAIN_SCENARIOS[k % len(TRAIN_SCENARIOS)], k) for k in range(r.train_worlds)]
    train += [("mixed-random", r.train_worlds + j) for j in range(r.extra_mixed_worlds)]
    val = [
        (TRAIN_SCENARIOS[k % len(TRAIN_SCENARIOS)], VAL_SEED_OFFSET + k)
        for k in range(r.val_worlds)
    ]
    jobs = [(name, seed, r.frames_per_world, r.shifted_views, *size) for name, seed in train]
    return jobs + [
        (name, seed, r.val_frames_per_world, r.shifted_views, *size) for name, seed in val
    ]


def _cache_name(job: tuple) -> str:
    scenario, seed, frames, views, road_m, w, h, shift_m, yaw_deg = job
    return (
        f"world-{scenario}-seed{seed}-f{frames}-v{views}-{road_m:g}m-{w}x{h}"
        f"-shift{shift_m:g}m-yaw{yaw_deg:g}deg.npz"
    )


CACHE_FORMAT = "pilotnet.world-samples.v1"


def save_world_cache(path: Path, samples: SampleSet) -> None:
    """Write one world's samples as plain arrays (.npz, atomically); no pickled objects."""
    meta = json.dumps({"format": CACHE_FORMAT, "group_names": list(samples.group_names)})

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.savez would append .npz to a name
            np.savez(
                f,
                inputs=samples.inputs.numpy(),
                labels=samples.labels.numpy(),
                weights=samples.weights.numpy(),
                groups=np.asarray(samples.groups, np.int64),
                views=np.asarray(samples.views, np.int8),
                meta=np.array(meta),
            )

    write_atomically(path, write, suffix=".npz")


def load_world_cache(path: Path) -> SampleSet:
    """One world's samples from `save_world_cache`'s file; ValueError if it is not one."""
    import torch

    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
            if meta.get("format") != CACHE_FORMAT:
                raise ValueError(f"format {meta.get('format')!r}, not {CACHE_FORMAT}")
            return SampleSet(
                torch.from_numpy(z["inputs"]),
                torch.from_numpy(z["labels"]),
                torch.from_numpy(z["weights"]),
                z["groups"],
                [str(n) for n in meta["group_names"]],
                z["views"],
            )
    except (OSError, EOFError, KeyError, TypeError, ValueError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a world-samples cache file ({e})") from None


def _cached_worlds(jobs: list[tuple], cache_dir: Path) -> dict[int, SampleSet]:
    """The jobs' samples found in `cache_dir`; a file that does not load is rendered again."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    found: dict[int, SampleSet] = {}
    for i, job in enumerate(jobs):
        f = cache_dir / _cache_name(job)
        if f.exists():
            try:
                found[i] = load_world_cache(f)
            except ValueError as e:
                print(f"note: {e}; rendering that world again", file=sys.stderr)
    old = sorted(cache_dir.glob("world-*.pt"))
    if old:  # caches of earlier versions were pickles: never loaded, whoever wrote them
        print(
            f"note: {cache_dir}: {len(old)} old .pt cache files ignored (not loaded: they are "
            "pickles); delete them",
            file=sys.stderr,
        )
    return found


def generate(
    recipe: ShipRecipe, workers: int = 2, progress: bool = True, cache_dir: Path | None = None
) -> tuple[SampleSet, SampleSet]:
    """(train, validation) samples of the recipe's worlds; each world's samples are kept in
    `cache_dir` (if given), so a resumed or enlarged rebuild renders only what is missing."""
    import torch
    from tqdm import tqdm

    r = recipe
    jobs = _jobs(r)
    results: dict[int, SampleSet] = {} if cache_dir is None else _cached_worlds(jobs, cache_dir)
    todo = [i for i in range(len(jobs)) if i not in results]
    bar = tqdm(
        total=len(jobs),
        initial=len(results),
        disable=not progress,
        desc="render worlds",
        unit="world",
    )

    def keep(i: int, res: SampleSet) -> None:
        results[i] = res
        if cache_dir is not None:
            save_world_cache(cache_dir / _cache_name(jobs[i]), res)
        bar.update(1)

    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(workers) as pool:
            for i, res in zip(todo, pool.map(_world_job, [jobs[i] for i in todo]), strict=True):
                keep(i, res)
    else:
        for i in todo:
            keep(i, _world_job(jobs[i]))
    bar.close()
    n_train = r.train_worlds + r.extra_mixed_worlds
    train_set = concat([results[i] for i in range(n_train)])
    val_set = concat([results[i] for i in range(n_train, len(jobs))])
    train_set.weights = torch.from_numpy(
        curve_weights(train_set.labels.numpy(), max_ratio=r.curve_max_ratio)
    )
    return train_set, val_set


def check_dagger(r: ShipRecipe) -> None:
    """A one-line error for DAgger settings that cannot run (before anything is rendered)."""
    if not r.dagger_worlds:
        return
    most = VAL_SEED_OFFSET - DAGGER_SEED_OFFSET
    if not 0 < r.dagger_worlds <= most:
        raise PilotNetError(f"DAgger worlds: {r.dagger_worlds}, expected 1 to {most}")
    if not 0 < r.dagger_after_steps < r.steps:
        raise PilotNetError(
            f"DAgger after {r.dagger_after_steps} steps: expected 1 to {r.steps - 1} "
            f"(the run has {r.steps})"
        )
    if r.dagger_every < 1:
        raise PilotNetError(f"DAgger: every {r.dagger_every}-th frame, expected >= 1")
    if not 0.0 <= r.dagger_dusk_share <= 1.0:
        raise PilotNetError(f"DAgger dusk share: {r.dagger_dusk_share}, expected 0 to 1")
    from pilotnet.sim.scenarios import SCENARIOS

    unknown = [s for s in r.dagger_scenarios if s not in SCENARIOS]
    if unknown or not r.dagger_scenarios:
        raise PilotNetError(
            f"DAgger scenarios: {', '.join(unknown) or 'none given'}; known: {', '.join(SCENARIOS)}"
        )


def dusk_worlds(n: int, share: float) -> list[bool]:
    """Which of n DAgger worlds are driven at dusk: spread evenly, round(n * share) of them
    (share 0.5: the 2nd, 4th, ...)."""
    return [math.floor((k + 1) * share + 1e-9) > math.floor(k * share + 1e-9) for k in range(n)]


class DaggerJob(NamedTuple):
    """One DAgger world to drive (sent to a worker process)."""

    scenario: str
    seed: int
    every: int
    road_m: float
    width: int
    height: int
    after: int
    dusk: bool


def _dagger_jobs(r: ShipRecipe) -> list[DaggerJob]:
    """One job per DAgger world: the recipe's scenarios in turn, seeds from 200."""
    names = r.dagger_scenarios
    dusk = dusk_worlds(r.dagger_worlds, r.dagger_dusk_share)
    return [
        DaggerJob(
            names[k % len(names)],
            DAGGER_SEED_OFFSET + k,
            r.dagger_every,
            r.road_m,
            r.render_width,
            r.render_height,
            r.dagger_after_steps,
            dusk[k],
        )
        for k in range(r.dagger_worlds)
    ]


def _dagger_cache_name(job: DaggerJob) -> str:
    light = "-dusk" if job.dusk else ""
    return (
        f"driven-{job.scenario}-seed{job.seed}{light}-every{job.every}-after{job.after}-"
        f"{job.road_m:g}m-{job.width}x{job.height}.npz"
    )


def _dagger_job_world(job: DaggerJob) -> World:
    """The world a DAgger job drives: its scenario's world for the seed, lit at dusk if asked."""
    from pilotnet.sim.scenarios import lighting, make_world

    world = make_world(job.scenario, job.seed, job.road_m)
    if job.dusk:  # the same road and objects, lit at dusk (its own draw of the sun's direction)
        world.lighting = lighting(np.random.default_rng([job.seed, 1]), "dusk")
    return world


def _dagger_job(job: DaggerJob) -> SampleSet:
    """One DAgger world's samples, driven by the model the worker inherited (fork)."""
    import torch

    from pilotnet.sim.camera import Camera
    from pilotnet.training import simdrives

    torch.set_num_threads(1)  # one process per core
    model = simdrives._WORKER["model"]
    cam = Camera(width=job.width, height=job.height)
    return simdrives.driven_samples(
        model, _dagger_job_world(job), cam, Camera().default_roi(), job.every
    )


def dagger_samples(
    model, r: ShipRecipe, workers: int, progress: bool, cache_dir: Path | None
) -> SampleSet:
    """The recipe's DAgger samples driven by `model` (cached per world: the model that drives
    is the one this rebuild had after `dagger_after_steps` steps, so the cache is this OUT's)."""
    import multiprocessing as mp

    from tqdm import tqdm

    from pilotnet.training import simdrives

    jobs = _dagger_jobs(r)
    results: dict[int, SampleSet] = {}
    if cache_dir is not None:
        cache_dir.mkdir(parents=True, exist_ok=True)
    for i, job in enumerate(jobs):
        f = cache_dir / _dagger_cache_name(job) if cache_dir else None
        if f is not None and f.exists():
            try:
                results[i] = load_world_cache(f)
            except ValueError as e:
                print(f"note: {e}; driving that world again", file=sys.stderr)
    todo = [i for i in range(len(jobs)) if i not in results]
    bar = tqdm(total=len(jobs), initial=len(results), disable=not progress, desc="DAgger drives")
    model.eval()
    simdrives._WORKER.update(model=model)
    try:
        with ProcessPoolExecutor(max(1, workers), mp_context=mp.get_context("fork")) as pool:
            for i, res in zip(todo, pool.map(_dagger_job, [jobs[i] for i in todo]), strict=True):
                results[i] = res
                if cache_dir is not None:
                    save_world_cache(cache_dir / _dagger_cache_name(jobs[i]), res)
                bar.update(1)
    finally:
        simdrives._WORKER.clear()
        bar.close()
    return concat([results[i] for i in range(len(jobs))])


def _add_dagger(r, train_set, val_set, out, cfg, roi, prov, workers, progress):
    """Train to `dagger_after_steps` and return the training set with the DAgger samples the
    model then drives into, and the seconds the drives took (the training that follows resumes
    from OUT/checkpoint.pt)."""
    import torch

    train(train_set, val_set, out, cfg, roi=roi, provenance=prov, progress=progress,
          stop_after=r.dagger_after_steps)  # fmt: skip
    t0 = time.monotonic()
    half = load_checkpoint(out / "checkpoint.pt").model  # weights in 1/m, as it drives
    extra = dagger_samples(half, r, workers, progress, out / "worlds")
    t_drive = time.monotonic() - t0
    print(f"DAgger: {len(extra)} driven samples in {t_drive:.0f} s", flush=True)
    joined = concat([train_set, extra])
    joined.weights = torch.from_numpy(
        curve_weights(joined.labels.numpy(), max_ratio=r.curve_max_ratio)
    )
    return joined, t_drive


def backup_name(path: Path, now: _dt.datetime | None = None) -> Path:
    """A free name beside `path` for the file it replaces: NAME.bak-YYYYMMDDTHHMMSSZ[-k]."""
    stamp = (now or _dt.datetime.now(_dt.timezone.utc)).strftime("%Y%m%dT%H%M%SZ")
    candidate = path.with_name(f"{path.name}.bak-{stamp}")
    k = 1
    while candidate.exists():
        candidate = path.with_name(f"{path.name}.bak-{stamp}-{k}")
        k += 1
    return candidate


def check_replaceable(target: Path) -> None:
    """Refuse at once (not after the rebuild) a shipped file whose folder cannot be written."""
    folder = target.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise PilotNetError(f"{target}: cannot replace it: folder {folder} is not writable")


def replace_shipped_file(model_file: Path, target: Path) -> Path | None:
    """Copy `model_file` onto `target` atomically, keeping the old target beside it; returns the
    backup's path (None where there was no old file)."""
    backup = None
    if target.exists():
        backup = backup_name(target)
        shutil.copy2(target, backup)
    write_atomically(target, lambda tmp: shutil.copyfile(model_file, tmp), suffix=".pt")
    return backup


def _train_config(r: ShipRecipe, seed: int) -> TrainConfig:
    return TrainConfig(
        steps=r.steps,
        batch_size=r.batch_size,
        lr=r.lr,
        warmup_steps=r.warmup_steps,
        mirror=r.mirror,
        photometric=r.photometric,
        activation_l1=r.activation_l1,
        seed=seed,
        eval_every=max(1, r.steps // 20),
    )


def _dusk_note(r: ShipRecipe) -> str:
    n = sum(dusk_worlds(r.dagger_worlds, r.dagger_dusk_share))
    return f"; {n} of them at dusk" if n else ""


def _provenance(r: ShipRecipe) -> dict:
    return {
        "data": "road world (pilotnet.sim) only: procedurally generated, no third-party images",
        "train_worlds": f"seeds 0..{r.train_worlds - 1}, scenarios in turn; seeds "
        f"{r.train_worlds}..{r.train_worlds + r.extra_mixed_worlds - 1} mixed-random",
        **(
            {
                "dagger_worlds": f"seeds {DAGGER_SEED_OFFSET}..{DAGGER_SEED_OFFSET + r.dagger_worlds - 1}"
                f" ({', '.join(r.dagger_scenarios)} in turn{_dusk_note(r)}), driven by the model "
                f"after {r.dagger_after_steps} steps"
            }
            if r.dagger_worlds > 0
            else {}
        ),
        "validation_worlds": f"seeds {VAL_SEED_OFFSET}..{VAL_SEED_OFFSET + r.val_worlds - 1}",
        "recipe": r.to_dict(),
        "rebuild": "pilotnet train --ship",
        "machine": f"{platform.machine()} {os.cpu_count()} cpus",
    }


def rebuild_shipped(
    out: str | os.PathLike | None = None,
    steps: int | None = None,
    seed: int = 0,
    progress: bool = True,
    recipe: ShipRecipe | None = None,
    workers: int = 2,
    replace_shipped: bool = False,
    shipped: str | os.PathLike | None = None,
) -> Path:
    """Generate the drives, train, and write the finished model to OUT/pilotnet.pt (returned).

    Only `replace_shipped` also replaces `shipped` (default: the package's weights), keeping the
    old file beside it as pilotnet.pt.bak-<UTC time>.
    """
    from pilotnet.sim.camera import Camera

    r = recipe or ShipRecipe()
    if steps is not None:
        r = ShipRecipe(**{**r.to_dict(), "steps": steps})
    check_dagger(r)
    out = Path(out or "runs/ship")
    shipped = Path(shipped or _checkpoint.SHIPPED_MODEL)
    if replace_shipped:
        check_replaceable(shipped)
    t0 = time.monotonic()
    train_set, val_set = generate(r, workers, progress, cache_dir=out / "worlds")
    t_data = time.monotonic() - t0
    print(
        f"rendered {len(train_set)} training and {len(val_set)} validation samples in {t_data:.0f} s",
        flush=True,
    )
    cfg = _train_config(r, seed)
    roi = Camera().default_roi()
    t_drive = 0.0
    if r.dagger_worlds > 0:
        # Rebinding the name frees the set without DAgger's samples (2.5 GB) for the last steps.
        train_set, t_drive = _add_dagger(
            r, train_set, val_set, out, cfg, roi, _provenance(r), workers, progress
        )
    res = train(train_set, val_set, out, cfg, roi=roi, provenance=_provenance(r), progress=progress)
    del train_set, val_set  # the samples are the rebuild's bulk; the model alone is written now
    t_all = time.monotonic() - t0
    ck = load_checkpoint(out / "model.pt")
    prov = {
        **ck.provenance,
        "data_seconds": round(t_data),
        "train_seconds": round(res.seconds),
        **({"dagger_seconds": round(t_drive)} if r.dagger_worlds > 0 else {}),
        "total_seconds": round(t_all),
        "built": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    path = save_checkpoint(out / "pilotnet.pt", ck.model, ck.roi, prov)
    f = res.final
    print(
        f"model {path}: {res.steps_done} steps, validation MAE {f.get('val_mae', float('nan')):.5f} 1/m; "
        f"data {t_data:.0f} s + training {res.seconds:.0f} s"
        + (f" + DAgger drives {t_drive:.0f} s" if r.dagger_worlds > 0 else "")
        + f" = {t_all / 60:.1f} min",
        flush=True,
    )
    if replace_shipped:
        backup = replace_shipped_file(path, shipped)
        kept = f"; the old one is kept as {backup}" if backup else ""
        print(f"replaced the shipped model {shipped}{kept}", flush=True)
    else:
        print(f"the shipped model {shipped} is unchanged (--replace-shipped replaces it)")
    return path
