"""The whole-log analysis pipeline on one machine: open the job, skip what is done, run the rest.

Parts go to worker processes (spawned, one torch and OpenCV thread each), which decode,
preprocess and run the network in batches and send back the part's columns; the parent commits
each part as it arrives, so an interrupted run loses only the parts in flight. With the network on
an accelerator (`device` other than "cpu") the workers only decode and preprocess, and the parent
runs the network. `pilotnet.analysis.ray_runner` runs the same parts as Ray tasks instead.
"""

from __future__ import annotations

import itertools
import json
import multiprocessing as mp
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pilotnet.analysis.table as table
from pilotnet.analysis.compute import Models, analyse_batches, analyse_part
from pilotnet.analysis.frames import iter_batches, packed, unpacked
from pilotnet.analysis.job import (
    Job,
    LogJob,
    ModelInfo,
    Part,
    Settings,
    log_identity,
    weights_digest,
)
from pilotnet.atomic import check_not_input
from pilotnet.errors import PilotNetError, RecordingError
from pilotnet.model.roi import Roi

SIDECAR_SUFFIX = ".roi.json"  # the explorer's ROI file beside a log (app/catalog.py)


@dataclass
class LogOutcome:
    """What happened to one log: its table, whether it was computed or found, its rows."""

    log: str
    table: Path
    status: str  # "analysed", "resumed: K of N parts were done", "already analysed: skipped"
    rows: int
    unreadable: int  # rows whose frame could not be decoded (their `error` says why)


# --- the job --------------------------------------------------------------------------------


def sidecar_roi(log: Path) -> Roi | None:
    """The ROI the explorer saved beside `log`, or None; a damaged sidecar is an error naming it."""
    side = log.with_name(log.name + SIDECAR_SUFFIX)
    if not side.exists():
        return None
    try:
        d = json.loads(side.read_text())
        return Roi(**{k: float(d["roi"][k]) for k in ("left", "top", "width", "height")})
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise RecordingError(f"{side}: not a ROI sidecar ({e})") from None


def log_roi(rec, path: Path, model, roi: Roi | None) -> tuple[Roi, str]:
    """The ROI as the explorer picks it: given, the log's, its sidecar, the model's, the default."""
    if roi is not None:
        return roi, "--roi"
    if rec.roi is not None:
        return rec.roi, "the log's metadata"
    side = sidecar_roi(path)
    if side is not None:
        return side, "the sidecar " + path.name + SIDECAR_SUFFIX
    if getattr(model, "roi", None) is not None:
        return model.roi, "the model's checkpoint"
    return Roi(), "the default"


def _log_job(path: Path, model, roi: Roi | None) -> LogJob:
    from pilotnet.logs.reader import RecordingWarning, open_recording

    if path.is_dir():
        raise RecordingError(f"{path}: is a folder, not a drive log")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RecordingWarning)
        with open_recording(path) as rec:
            r, source = log_roi(rec, path, model, roi)
            job = LogJob(
                str(path.resolve()), path.stem, len(rec), r, source, log_identity(path, rec)
            )
    for w in caught:  # what indexing assumed or recovered, once per log, as one line each
        warnings.warn(w.message, RecordingWarning, stacklevel=3)
    return job


def open_job(
    logs: Sequence[str | os.PathLike],
    model_spec: str | None = None,
    compare_spec: str | None = None,
    settings: Settings | None = None,
    device: str = "cpu",
    roi: Roi | None = None,
) -> tuple[Job, Models]:
    """Resolve the models and open every log once (bad input fails here, before any work)."""
    from pilotnet.model.steering import input_spec, resolve_model

    if not logs:
        raise PilotNetError("no logs given")
    model, label, _notes = resolve_model(model_spec)
    spec = input_spec(model)
    compare = None
    if compare_spec is not None:
        cm, clabel, _cnotes = resolve_model(compare_spec)
        cs = input_spec(cm)
        if (cs.size, cs.colour) != (spec.size, spec.colour):
            raise PilotNetError(
                f"{compare_spec}: takes {cs.size[0]}x{cs.size[1]} {cs.colour} input, --model "
                f"{spec.size[0]}x{spec.size[1]} {spec.colour}; analyse compares models of one "
                "input kind (the explorer's --compare takes any two)"
            )
        compare = (cm, clabel)
    jobs = [_log_job(Path(p), model, roi) for p in logs]
    names: dict[str, str] = {}
    for j in jobs:
        if j.name in names and names[j.name] != j.path:
            raise PilotNetError(
                f"{j.path}: has the same name as {names[j.name]}; their tables would collide "
                "(analyse them into different --out folders)"
            )
        names[j.name] = j.path
    unique = tuple({j.path: j for j in jobs}.values())
    job = Job(
        logs=unique,
        settings=settings or Settings(),
        model=ModelInfo(label, weights_digest(model), spec.size, spec.colour),
        compare=ModelInfo(compare[1], weights_digest(compare[0]), spec.size, spec.colour)
        if compare
        else None,
        device=device,
    )
    return job, Models(model, compare[0] if compare else None)


# --- what is left to do --------------------------------------------------------------------


@dataclass
class Plan:
    """Per log: the parts still to compute (empty when its table is there) and what was found."""

    pending: list[list[Part]]
    status: list[str]


def plan(job: Job, out: Path, overwrite: bool = False) -> Plan:
    """What is left; PilotNetError for a finished table made otherwise, unless `overwrite`."""
    pending: list[list[Part]] = []
    status: list[str] = []
    for k in range(len(job.logs)):
        found = table.existing_table(out, job, k)
        if found == "same" and not overwrite:
            pending.append([])
            status.append("already analysed: skipped")
            continue
        if found and found != "same" and not overwrite:
            raise PilotNetError(
                f"{table.final_path(out, job, k)}: already exists and {found}; "
                "pass --overwrite to replace it, or choose another --out"
            )
        stale = table.stale_parts(out, job, k)
        parts = job.parts(k)
        todo = [p for p in parts if not table.finished_part(out, job, p)]
        pending.append(todo)
        done = len(parts) - len(todo)
        said = f"resumed: {done} of {len(parts)} parts were done" if done else "analysed"
        status.append(said + ("; parts made with other settings were removed" if stale else ""))
    return Plan(pending, status)


def finish(job: Job, out: Path, plan_: Plan) -> list[LogOutcome]:
    """Join every log's parts into its table (logs already done are left as they are)."""
    import pyarrow.parquet as pq

    outcomes = []
    for k, log in enumerate(job.logs):
        path = table.final_path(out, job, k)
        if plan_.status[k] != "already analysed: skipped":
            table.join_parts(out, job, k)
        errors = pq.read_table(path, columns=["error"]).column("error")
        unreadable = len(errors) - errors.null_count
        outcomes.append(LogOutcome(log.path, path, plan_.status[k], len(errors), unreadable))
    return outcomes


# --- running the parts here ----------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(models: Models, job: Job, counter, prepare_only: bool) -> None:
    import cv2
    import torch

    torch.set_num_threads(1)  # the workers are the parallelism; threads would fight over cores
    cv2.setNumThreads(1)
    _WORKER.update(models=models, job=job, counter=counter, prepare_only=prepare_only)


def _counted(batches: Iterator, counter, warmup: bool) -> Iterator:
    """The batches, adding each one's rows to the shared counter (the warm-up frame is no row)."""
    for k, b in enumerate(batches):
        yield b
        with counter.get_lock():
            counter.value += len(b.frames) - (1 if warmup and k == 0 else 0)


def _work(part: Part):
    w = _WORKER
    batches = _counted(iter_batches(w["job"], part), w["counter"], part.has_warmup)
    if w["prepare_only"]:
        return part, [packed(b) for b in batches]
    return part, analyse_batches(w["models"], w["job"], part, batches)


def default_workers(device: str) -> int:
    n = os.cpu_count() or 1
    return n if device == "cpu" else max(1, n - 1)


def run_parts(
    job: Job,
    models: Models,
    parts: list[Part],
    commit: Callable[[Part, dict], None],
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
    split: bool | None = None,
) -> None:
    """Compute `parts` and `commit` each as it finishes; workers=0 runs them in this process.

    `split` (default: when the network is not on the CPU) has the workers only decode and
    preprocess, and this process run the network.
    """
    workers = default_workers(job.device) if workers is None else workers
    split = job.device != "cpu" if split is None else split
    if workers == 0 or not parts:
        _run_here(job, models, parts, commit, progress)
    else:
        _run_pool(job, models, parts, commit, workers, progress, split)


@contextmanager
def _one_thread():
    """torch on one thread, as the workers and Ray tasks run: the same arithmetic, same table."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _run_here(job, models, parts, commit, progress) -> None:
    with _one_thread():
        for part in parts:
            cols = analyse_part(models, job, part)
            commit(part, cols)
            if progress:
                progress(len(cols["frame"]))


def _run_pool(job, models, parts, commit, workers, progress, split) -> None:
    ctx = mp.get_context("spawn")  # no fork of a process that holds torch's and OpenMP's threads
    counter = ctx.Value("q", 0)
    reported = 0
    todo = iter(parts)
    args = (None if split else models, job, counter, split)
    with ctx.Pool(workers, _init_worker, args) as pool, _one_thread():
        # At most two parts per worker in flight, so memory stays bounded; each part is
        # committed as soon as it is back, in whatever order, so an interruption loses little.
        flight = [pool.apply_async(_work, (p,)) for p in itertools.islice(todo, 2 * workers)]
        while flight:
            done = [r for r in flight if r.ready()]
            if not done:
                flight[0].wait(0.1)
                reported = _report(counter, reported, progress)
                continue
            for r in done:
                flight.remove(r)
                part, result = r.get()
                if split:
                    result = analyse_batches(models, job, part, map(unpacked, result))
                commit(part, result)
                flight += [pool.apply_async(_work, (p,)) for p in itertools.islice(todo, 1)]
        _report(counter, reported, progress)


def _report(counter, reported: int, progress) -> int:
    now = counter.value
    if progress and now > reported:
        progress(now - reported)
    return now


def run(
    job: Job,
    models: Models,
    out: Path,
    *,
    workers: int | None = None,
    overwrite: bool = False,
    progress: Callable[[int], Callable[[int], None]] | None = None,
    ray_address: str | None = None,
    use_ray: bool = False,
) -> list[LogOutcome]:
    """Analyse every log of `job` into `out` (created), resuming what an earlier run committed.

    `progress(total)` makes the callback that is told how many more frames were analysed.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for k in range(len(job.logs)):  # an output never replaces an input
        check_not_input(table.final_path(out, job, k), [log.path for log in job.logs])
    p = plan(job, out, overwrite)
    pending = [part for parts in p.pending for part in parts]
    total = sum(part.stop - part.first for part in pending)
    tick = progress(total) if progress else None

    def commit(part: Part, cols: dict) -> None:
        table.write_part(out, job, part, table.to_table(job, part, cols))

    if use_ray:
        from pilotnet.analysis.ray_runner import run_parts_on_ray

        run_parts_on_ray(job, models, pending, commit, ray_address, tick)
    else:
        run_parts(job, models, pending, commit, workers, tick)
    return finish(job, out, p)
