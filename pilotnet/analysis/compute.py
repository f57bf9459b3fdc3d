"""One part of a log analysed: model outputs, masks and their summaries, stability, deletion, compare.

`analyse_part` runs in a worker process or a Ray task; `analyse_batches` is the network half,
which the command runs in its own process when the network is on an accelerator. Both give the
same columns: one row per analysed frame, NaN where a frame could not be read (and `error` says
why) or where a value is undefined (a flat mask, the first frame's stability).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from pilotnet.analysis.frames import Batch, iter_batches
from pilotnet.analysis.job import Job, Part
from pilotnet.analysis.summary import (
    mask_summaries,
    mean_abs_difference,
    pairwise_correlation,
    summary_names,
)
from pilotnet.explain.deletion import deletion_curves
from pilotnet.explain.stability import correlation
from pilotnet.explain.visualbackprop import visual_backprop

COMPARE_PREFIX = "compare_"


@dataclass
class Models:
    """The model and the optional second one (`--compare`), on the job's device."""

    model: nn.Module
    compare: nn.Module | None = None


def model_columns(settings, prefix: str = "") -> list[str]:
    """The float columns computed for one model, in table order."""
    names = ["steering_model", "steering_error"]
    names += summary_names(settings.grid_rows, settings.grid_cols) + ["stability"]
    if settings.deletion:
        names += ["deletion_area", "insertion_area"]
    return [prefix + n for n in names]


def float_columns(settings, compare: bool) -> list[str]:
    """Every float column of the table, in order."""
    names = ["steering_driver", *model_columns(settings)]
    if compare:
        names += model_columns(settings, COMPARE_PREFIX)
        names += [
            "models_output_difference",
            "models_mask_correlation",
            "models_mask_mean_abs_difference",
        ]
    return names


def for_analysis(model: nn.Module) -> nn.Module:
    """A copy of the model with its weights in channels-last order, which CPU convolutions run
    faster in (the caller's model is left as it is)."""
    return copy.deepcopy(model).to(memory_format=torch.channels_last)  # type: ignore[call-overload]


def _network_tensor(x: np.ndarray, device: str) -> torch.Tensor:
    return torch.from_numpy(x).to(device).contiguous(memory_format=torch.channels_last)


@torch.inference_mode()
def _run_model(model: nn.Module, x: np.ndarray, device: str) -> tuple[np.ndarray, np.ndarray]:
    """(outputs (G,) float64, masks (G, H, W) float32) of VisualBackProp's one forward pass."""
    res = visual_backprop(model, _network_tensor(x, device))
    return res.output[:, 0].double().cpu().numpy(), res.mask[:, 0].float().cpu().numpy()


def _deletion(model: nn.Module, x: np.ndarray, masks: np.ndarray, steps: int, device: str):
    """Deletion and insertion areas (G,) each, in the mask's order (no random floor)."""
    dele, ins = np.full(len(x), math.nan), np.full(len(x), math.nan)
    for g in range(len(x)):
        xi = _network_tensor(x[g : g + 1], device)
        c = deletion_curves(model, xi, masks[g], steps=steps, random_orders=0)
        dele[g], ins[g] = c.deletion_area, c.insertion_area
    return dele, ins


class _ModelTrack:
    """One model's columns over a part, with the previous analysed frame's mask for stability."""

    def __init__(self, model: nn.Module, job: Job, prefix: str):
        self.model, self.job, self.prefix = model, job, prefix
        self.previous: np.ndarray | None = None  # mask of the previous row; None if unreadable
        self.masks_good = np.zeros((0, 1, 1), np.float32)  # the last batch's readable frames' masks

    def batch(self, batch: Batch, steering: np.ndarray) -> dict[str, np.ndarray]:
        s, good = self.job.settings, batch.good
        n = len(batch.frames)
        cols = {name: np.full(n, math.nan) for name in model_columns(s)}
        cols["steering_error"] = cols["steering_model"] - steering
        masks_g = np.zeros((0, 1, 1), np.float32)
        if good.any():  # a batch of unreadable frames only is all NaN
            out_g, masks_g = _run_model(self.model, batch.x, self.job.device)
            cols["steering_model"][good] = out_g
            cols["steering_error"] = cols["steering_model"] - steering
            for k, v in mask_summaries(masks_g, s.grid_rows, s.grid_cols).items():
                cols[k][good] = v
        masks: list[np.ndarray | None] = [None] * n
        for g, row in enumerate(np.flatnonzero(good).tolist()):
            masks[row] = masks_g[g]
        for row, mask in enumerate(masks):
            prev, self.previous = self.previous, mask
            if prev is not None and mask is not None:
                cols["stability"][row] = correlation(prev, mask)
        if s.deletion and good.any():
            d, i = _deletion(self.model, batch.x, masks_g, s.deletion_steps, self.job.device)
            cols["deletion_area"][good], cols["insertion_area"][good] = d, i
        self.masks_good = masks_g
        return {self.prefix + k: v for k, v in cols.items()}


def _empty_columns(job: Job) -> dict[str, list]:
    names = [
        "frame",
        "timestamp_ns",
        "error",
        *float_columns(job.settings, job.compare is not None),
    ]
    return {n: [] for n in names}


def analyse_batches(models: Models, job: Job, part: Part, batches: Iterable[Batch]) -> dict:
    """The part's columns (name -> numpy array or list of str) from its batches, warm-up removed."""
    tracks = [_ModelTrack(for_analysis(models.model), job, "")]
    if models.compare is not None:
        tracks.append(_ModelTrack(for_analysis(models.compare), job, COMPARE_PREFIX))
    acc = _empty_columns(job)
    for batch in batches:
        acc["frame"].append(batch.frames)
        acc["timestamp_ns"].append(batch.timestamps_ns)
        acc["error"].append(np.array(batch.errors, object))
        acc["steering_driver"].append(batch.steering)
        for track in tracks:
            for k, v in track.batch(batch, batch.steering).items():
                acc[k].append(v)
        if len(tracks) == 2:
            _compare_columns(acc, batch, tracks)
    skip = 1 if part.has_warmup else 0
    return {k: np.concatenate(v)[skip:] for k, v in acc.items()}


def _compare_columns(acc: dict, batch: Batch, tracks: list[_ModelTrack]) -> None:
    good, n = batch.good, len(batch.frames)
    a, b = tracks[0].masks_good, tracks[1].masks_good
    cols = {k: np.full(n, math.nan) for k in ("corr", "mad")}
    if good.any():
        cols["corr"][good] = pairwise_correlation(a, b)
        cols["mad"][good] = mean_abs_difference(a, b)
    diff = acc[COMPARE_PREFIX + "steering_model"][-1] - acc["steering_model"][-1]
    acc["models_output_difference"].append(diff)
    acc["models_mask_correlation"].append(cols["corr"])
    acc["models_mask_mean_abs_difference"].append(cols["mad"])


def analyse_part(models: Models, job: Job, part: Part) -> dict:
    """Decode, preprocess and analyse one part in this process (a CPU worker or a Ray task)."""
    return analyse_batches(models, job, part, iter_batches(job, part))
