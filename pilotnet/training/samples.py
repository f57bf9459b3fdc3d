"""Training samples: frames picked at 10 fps, curves over-sampled, augmented views, split by recording.

A `SampleSet` holds network inputs already preprocessed (uint8 YUV planes, 40 KB a sample) with
their labels, sampling weights and the group (recording or segment) each came from, so training
never decodes a video and the validation split can never share a drive with training.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from pilotnet.model.preprocess import INPUT_HEIGHT, INPUT_WIDTH

TRAIN_FPS = 10.0  # the paper samples its 30 fps video at 10 fps: neighbours are near duplicates
VIEW_RECORDED, VIEW_SHIFTED, VIEW_SIDE_CAMERA = 0, 1, 2  # what each sample's image is
VIEW_DRIVEN = 3  # a frame of a closed-loop drive by a model (DAgger, `simdrives.driven_samples`)


@dataclass
class SampleSet:
    """N preprocessed samples: inputs uint8 (N, 3, 66, 200) YUV, labels 1/m, weights, groups."""

    inputs: torch.Tensor  # (N, 3, 66, 200) uint8 YUV planes
    labels: torch.Tensor  # (N,) float32 inverse turning radius, 1/m
    weights: torch.Tensor  # (N,) float32 sampling weight (curve over-sampling), mean 1
    groups: np.ndarray  # (N,) int: which recording/segment; the validation split is by group
    group_names: list[str] = field(default_factory=list)  # name of each group id
    views: np.ndarray | None = (
        None  # (N,) int8: VIEW_RECORDED, VIEW_SHIFTED, VIEW_SIDE_CAMERA, VIEW_DRIVEN
    )

    def _views(self) -> np.ndarray:
        assert self.views is not None  # set by __post_init__
        return self.views

    def __post_init__(self) -> None:
        n = len(self.labels)
        if self.views is None:
            self.views = np.zeros(n, np.int8)
        if (
            self.inputs.shape[1:] != (3, INPUT_HEIGHT, INPUT_WIDTH)
            or self.inputs.dtype != torch.uint8
        ):
            raise ValueError(
                f"inputs must be uint8 (N, 3, 66, 200), got {self.inputs.dtype} {tuple(self.inputs.shape)}"
            )
        if not (len(self.inputs) == len(self.weights) == len(self.groups) == len(self.views) == n):
            raise ValueError("inputs, labels, weights and groups must have the same length")

    def __len__(self) -> int:
        return len(self.labels)

    def subset(self, index: np.ndarray) -> SampleSet:
        idx = torch.as_tensor(np.asarray(index, np.int64))
        return SampleSet(
            self.inputs[idx],
            self.labels[idx],
            self.weights[idx],
            self.groups[np.asarray(index, np.int64)],
            list(self.group_names),
            self._views()[np.asarray(index, np.int64)],
        )

    def recorded_only(self) -> SampleSet:
        """The views as recorded (no synthetic shifts, no side cameras): what validation scores."""
        return self.subset(np.flatnonzero(self.views == VIEW_RECORDED))

    def nbytes(self) -> int:
        return self.inputs.numel() + 12 * len(self)

    @staticmethod
    def empty() -> SampleSet:
        return SampleSet(
            torch.zeros((0, 3, INPUT_HEIGHT, INPUT_WIDTH), dtype=torch.uint8),
            torch.zeros(0),
            torch.zeros(0),
            np.zeros(0, np.int64),
        )


def concat(sets: Sequence[SampleSet]) -> SampleSet:
    """One SampleSet from several; group ids are renumbered so each set's groups stay distinct."""
    sets = [s for s in sets if len(s)]
    if not sets:
        return SampleSet.empty()
    names: list[str] = []
    groups = []
    for s in sets:
        offset = len(names)
        n_groups = max(len(s.group_names), int(s.groups.max()) + 1 if len(s) else 0)
        names += s.group_names + [f"group{offset + i}" for i in range(len(s.group_names), n_groups)]
        groups.append(s.groups + offset)
    return SampleSet(
        torch.cat([s.inputs for s in sets]),
        torch.cat([s.labels for s in sets]),
        torch.cat([s.weights for s in sets]),
        np.concatenate(groups),
        names,
        np.concatenate([s.views for s in sets]),
    )


def sample_at_fps(timestamps_ns: Sequence[int] | np.ndarray, fps: float = TRAIN_FPS) -> np.ndarray:
    """Indices of the frames nearest to a regular fps grid (all frames when the log is slower)."""
    t = np.asarray(timestamps_ns, np.int64)
    if len(t) == 0:
        return np.zeros(0, np.int64)
    if np.any(np.diff(t) < 0):
        raise ValueError("timestamps must be non-decreasing")
    step = 1e9 / fps
    grid = t[0] + np.arange(int((t[-1] - t[0]) // step) + 1) * step  # (K,) target times
    right = (
        np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
        if len(t) > 1
        else np.zeros(len(grid), np.int64)
    )
    left = right - 1 if len(t) > 1 else right
    nearest = np.where(np.abs(t[left] - grid) <= np.abs(t[right] - grid), left, right)
    return np.unique(nearest)


def curve_weights(
    steering: Sequence[float] | np.ndarray, bins: int = 10, max_ratio: float = 8.0
) -> np.ndarray:
    """Sampling weights that over-sample curves: rare |1/r| bins get up to max_ratio times more weight.

    The |steering| range is cut into `bins` equal bins; a sample's weight is 1 / (its bin's count),
    clipped to at most max_ratio times the weight of the fullest bin (so a handful of extreme frames
    is not repeated thousands of times), then scaled to mean 1.
    """
    s = np.abs(np.asarray(steering, np.float64))
    if len(s) == 0:
        return np.zeros(0, np.float32)
    top = s.max()
    if top == 0:
        return np.ones(len(s), np.float32)
    which = np.minimum((s / top * bins).astype(np.int64), bins - 1)  # (N,) bin of each sample
    counts = np.bincount(which, minlength=bins).astype(np.float64)
    w = 1.0 / counts[which]
    w = np.minimum(w, w.min() * max_ratio)
    return (w / w.mean()).astype(np.float32)


def split_groups(
    group_names: Sequence[str], val_fraction: float = 0.2, seed: int = 0
) -> tuple[list[int], list[int]]:
    """(train, validation) group ids: whole recordings go to one side, at least one on each side."""
    n = len(group_names)
    if n < 2:
        raise ValueError(
            f"a validation split by recording needs >= 2 recordings or segments, got {n}"
        )
    order = np.random.default_rng(seed).permutation(n)
    n_val = int(np.clip(round(val_fraction * n), 1, n - 1))
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def split_by_group(
    samples: SampleSet, val_fraction: float = 0.2, seed: int = 0
) -> tuple[SampleSet, SampleSet]:
    """Split samples into (train, validation) so that no group (recording) is on both sides."""
    names = samples.group_names or [f"group{i}" for i in range(int(samples.groups.max()) + 1)]
    train_ids, val_ids = split_groups(names, val_fraction, seed)
    in_val = np.isin(samples.groups, val_ids)
    return samples.subset(np.flatnonzero(~in_val)), samples.subset(np.flatnonzero(in_val))


def segment_ids(timestamps_ns: Iterable[int], segment_s: float) -> np.ndarray:
    """Cut one long log into consecutive segments of segment_s seconds (for a split of a single log)."""
    t = np.asarray(list(timestamps_ns), np.int64)
    if len(t) == 0:
        return np.zeros(0, np.int64)
    return ((t - t[0]) // int(segment_s * 1e9)).astype(np.int64)


# --- samples from drive logs (real or synthetic), with the paper's augmentation ----------------


def camera_of(rec, mount_height_m: float | None = None, pitch_rad: float | None = None):
    """The `CameraModel` of a recording: its metadata's calibration, else its intrinsics, else a guess.

    Mount height and pitch are not part of CameraInfo; synthetic drives store them in the metadata,
    real logs need them from the user (defaults 1.4 m and level, a typical roof camera).
    """
    import json
    import math

    from pilotnet.training.augment import CameraModel

    meta = rec.metadata.get("pilotnet", {}) if hasattr(rec, "metadata") else {}
    text = meta.get("calibration")
    d: dict = {}
    if text:
        try:
            d = json.loads(text) if isinstance(text, str) else dict(text)
        except ValueError:
            d = {}
    mount = meta.get("camera_mount")  # road-world recordings: intrinsics, height and pitch
    if mount:
        try:
            d.update(json.loads(mount) if isinstance(mount, str) else dict(mount))
        except ValueError:
            pass
    w, h = rec.width, rec.height
    if "fx" not in d and len(d.get("K", ())) == 9:  # CameraCalibration's row-major K
        k = [float(v) for v in d["K"]]
        d.update(fx=k[0], fy=k[4], cx=k[2], cy=k[5])
    if "fx" not in d:
        cal = getattr(rec, "calibration", None)
        if cal is not None and len(cal.K) == 9 and cal.K[0] > 0:
            d.update(
                fx=cal.K[0],
                fy=cal.K[4],
                cx=cal.K[2],
                cy=cal.K[5],
                width=cal.width,
                height=cal.height,
            )
        else:  # no intrinsics at all: a 60 degree lens, the usual dash-cam field of view
            f = (w / 2) / math.tan(math.radians(30))
            d.update(fx=f, fy=f, cx=w / 2, cy=h / 2, width=w, height=h)
    if "pitch_rad" not in d and "pitch_deg" in d:
        d["pitch_rad"] = math.radians(float(d["pitch_deg"]))
    if mount_height_m is not None:
        d["mount_height_m"] = mount_height_m
    if pitch_rad is not None:
        d["pitch_rad"] = pitch_rad
    cam = CameraModel.from_dict({"width": w, "height": h, **d})
    return cam if (cam.width, cam.height) == (w, h) else cam.scaled(w, h)


def frame_speeds(rec, indices: Sequence[int], default_mps: float) -> np.ndarray:
    """Speed (m/s) at each frame from the steering messages' `speed` field, else `default_mps`."""
    out = np.full(len(indices), float(default_mps))
    topic = getattr(rec, "steering_topic", None)
    if not topic:
        return out
    for k, i in enumerate(indices):
        try:
            msg = rec.message_at(topic, int(i))
        except Exception:  # a vendor message without a speed, or none near this frame
            msg = None
        v = msg.get("speed") if isinstance(msg, dict) else getattr(msg, "speed", None)
        if isinstance(v, (int, float)) and math.isfinite(v) and v >= 0:
            out[k] = float(v)
    return out


def smooth_steering(timestamps_ns, steering, sigma_s: float) -> np.ndarray:
    """The steering signal smoothed in time by a Gaussian of `sigma_s` seconds (NaN where the log
    has no value, and those left out of every mean); `sigma_s` 0 returns it unchanged.

    A keyboard driver steers in pulses: full lock for a few frames, then exactly 0 (72% of the
    Udacity simulator's labels). The frame after a pulse looks like the one in it, so a network
    can only learn the pulses' local mean; smoothing makes that mean the label.
    """
    t = np.asarray(timestamps_ns, np.int64)
    y = np.asarray(steering, np.float64)
    if sigma_s <= 0 or len(y) == 0:
        return y.copy()
    if np.any(np.diff(t) < 0):
        raise ValueError("timestamps must be non-decreasing")
    sec = (t - t[0]) / 1e9
    ok = ~np.isnan(y)
    lo = np.searchsorted(sec, sec - 3 * sigma_s, "left")
    hi = np.searchsorted(sec, sec + 3 * sigma_s, "right")
    out = np.full(len(y), np.nan)
    for i in np.nonzero(ok)[0]:  # windows of a few dozen frames: a loop is cheap next to decoding
        w = np.exp(-0.5 * ((sec[lo[i] : hi[i]] - sec[i]) / sigma_s) ** 2) * ok[lo[i] : hi[i]]
        out[i] = float(np.dot(w, np.nan_to_num(y[lo[i] : hi[i]])) / w.sum())
    return out


def recording_samples(
    rec,
    roi,
    fps: float = TRAIN_FPS,
    augment_per_frame: int = 2,
    augment_range=None,
    camera=None,
    default_speed_mps: float = 10.0,
    side_cameras: dict[str, float] | None = None,
    seed: int = 0,
    group_name: str | None = None,
    segment_s: float | None = None,
    curve_bins: int = 10,
    curve_max_ratio: float = 8.0,
    smooth_s: float = 0.0,
) -> SampleSet:
    """Samples from one log: each 10 fps frame as recorded, `augment_per_frame` randomly shifted and
    rotated views (flat-ground viewpoint transform, label corrected to return in 2 s), and each
    side camera (topic -> lateral offset in metres, right positive) as a fixed shift.

    Frames without a steering value are skipped. `segment_s` gives each segment of the log its own
    group so a single long log can still be split for validation. `smooth_s` smooths the steering
    in time first (`smooth_steering`).
    """
    from pilotnet.model.preprocess import to_network_input
    from pilotnet.training.augment import AugmentRange, corrected_steering, viewpoint_transform

    aug = augment_range or AugmentRange()
    cam = camera or camera_of(rec)
    rng = np.random.default_rng([seed, 0x5A4D])
    steering = smooth_steering(rec.timestamps_ns, rec.steering, smooth_s)
    idx = sample_at_fps(rec.timestamps_ns, fps)
    idx = idx[~np.isnan(steering[idx])]
    speeds = frame_speeds(rec, idx, default_speed_mps)
    seg = (
        segment_ids(rec.timestamps_ns, segment_s)[idx]
        if segment_s
        else np.zeros(len(idx), np.int64)
    )
    inputs, labels, groups, kinds = [], [], [], []
    for k, i in enumerate(idx):
        img = rec.image(int(i))
        views = [img]
        labs = [steering[i]]
        kinds.append(VIEW_RECORDED)
        shifts, yaws = aug.sample(rng, augment_per_frame)
        for d, psi in zip(shifts, yaws, strict=True):
            views.append(viewpoint_transform(img, cam, float(d), float(psi)))
            labs.append(corrected_steering(steering[i], d, psi, speeds[k]))
            kinds.append(VIEW_SHIFTED)
        for topic, offset in (side_cameras or {}).items():
            side = rec.image_at(topic, int(i), unchanged=False)
            if side is None:
                continue
            views.append(side)
            labs.append(corrected_steering(steering[i], offset, 0.0, speeds[k]))
            kinds.append(VIEW_SIDE_CAMERA)
        x = to_network_input(views, roi)  # (V, 3, 66, 200) float 0..255
        inputs.append(x.round().clamp(0, 255).to(torch.uint8))
        labels += labs
        groups += [int(seg[k])] * len(views)
    if not inputs:
        return SampleSet.empty()
    labels_arr = np.asarray(labels, np.float32)
    base = group_name or str(getattr(rec, "path", "recording"))
    n_groups = int(max(groups)) + 1
    names = [base] if n_groups == 1 else [f"{base}#{j}" for j in range(n_groups)]
    return SampleSet(
        torch.cat(inputs),
        torch.from_numpy(labels_arr),
        torch.from_numpy(curve_weights(labels_arr, curve_bins, curve_max_ratio)),
        np.asarray(groups, np.int64),
        names,
        np.asarray(kinds, np.int8),
    )
