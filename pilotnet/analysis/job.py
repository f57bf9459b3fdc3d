"""What an analysis run is: its settings, the logs and models it reads, and the parts it splits into.

A log's analysed frames (0, N, 2N, ... for `every=N`) are cut into parts of `part_frames` rows.
A part is the unit of work (one worker task, one Ray task) and of resuming: each is committed to
its own file as it finishes. Batches never cross a part's edge and each part's first batch
starts at its first frame, so the arithmetic, and so the table, does not depend on which worker
or machine computed a part. A part that does not start the log also analyses the frame before it
(not written) so that its first row's stability is against the previous analysed frame too.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pilotnet.explain.deletion import DEFAULT_STEPS
from pilotnet.model.roi import Roi

TABLE_FORMAT = "pilotnet-analysis"
TABLE_VERSION = 1
DEFAULT_PART_FRAMES = 1024
DEFAULT_BATCH = 128


@dataclass(frozen=True)
class Settings:
    """What is computed; a finished table is reused only for the same settings."""

    every: int = 1
    deletion: bool = False
    deletion_steps: int = DEFAULT_STEPS
    grid_rows: int = 3
    grid_cols: int = 3
    batch_size: int = DEFAULT_BATCH
    part_frames: int = DEFAULT_PART_FRAMES
    method: str = "visualbackprop"
    stability: str = "pearson correlation with the previous analysed frame's mask, uncompensated"

    def __post_init__(self) -> None:
        for name in ("every", "deletion_steps", "grid_rows", "grid_cols", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, not {getattr(self, name)}")
        if self.part_frames < 1:
            raise ValueError(f"part_frames must be at least 1, not {self.part_frames}")


@dataclass(frozen=True)
class ModelInfo:
    """A model as the table's metadata names it: what `--model` said, and its weights' digest."""

    label: str
    weights_sha256: str
    input_size: tuple[int, int] = (66, 200)  # the network input its card asks for (h, w)
    colour: str = "YUV"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["input_size"] = list(self.input_size)
        return d


@dataclass(frozen=True)
class LogJob:
    """One log to analyse: where it is, how many frames, which ROI, and what identifies it."""

    path: str
    name: str  # the table's file name stem and `log` column
    frames: int
    roi: Roi
    roi_source: str
    identity: dict = field(default_factory=dict)  # size, first/last frame time, topics

    def analysed_frames(self, every: int) -> int:
        """How many frames `every` picks: 0, every, 2*every, ... below `frames`."""
        return (self.frames + every - 1) // every

    def to_dict(self) -> dict:
        d = asdict(self)
        d["roi"] = self.roi.to_dict()
        return d


@dataclass(frozen=True)
class Part:
    """Rows `first`..`stop-1` of a log's analysed frames (frame = row * every)."""

    log: int  # index into the job's logs
    number: int
    first: int
    stop: int

    def frames(self, every: int) -> list[int]:
        """The frame numbers this part analyses, the warm-up frame (for stability) first if any."""
        rows = range(self.first - 1 if self.first > 0 else 0, self.stop)
        return [r * every for r in rows]

    @property
    def has_warmup(self) -> bool:
        return self.first > 0


def parts_of(log_index: int, analysed: int, part_frames: int) -> list[Part]:
    """A log's analysed rows cut into parts of `part_frames` (the last one shorter)."""
    return [
        Part(log_index, k, start, min(start + part_frames, analysed))
        for k, start in enumerate(range(0, analysed, part_frames))
    ]


@dataclass(frozen=True)
class Job:
    """Everything a worker needs: the logs, the settings, the models' identities and the device."""

    logs: tuple[LogJob, ...]
    settings: Settings
    model: ModelInfo
    compare: ModelInfo | None = None
    device: str = "cpu"

    def parts(self, log_index: int) -> list[Part]:
        n = self.logs[log_index].analysed_frames(self.settings.every)
        return parts_of(log_index, n, self.settings.part_frames)

    def key(self, log_index: int) -> dict:
        """What must match for a table or a part of `log_index` to be reused (no paths or times)."""
        log = self.logs[log_index]
        return {
            "format": TABLE_FORMAT,
            "version": TABLE_VERSION,
            "log": {
                "name": log.name,
                "frames": log.frames,
                "roi": log.roi.to_dict(),
                **log.identity,
            },
            "model": self.model.weights_sha256,
            "compare": self.compare.weights_sha256 if self.compare else None,
            "settings": asdict(self.settings),
            "device": "cpu" if self.device == "cpu" else "accelerator",
        }

    def key_digest(self, log_index: int) -> str:
        text = json.dumps(self.key(log_index), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def weights_digest(model) -> str:
    """sha256 over a model's parameters and buffers (names, shapes, bytes), in state_dict order."""
    h = hashlib.sha256()
    for name, t in model.state_dict().items():
        t = t.detach().cpu().contiguous()
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype};".encode())
        h.update(t.numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def log_identity(path: Path, rec) -> dict:
    """What tells one log from another without reading it all: size, frames' times, topics."""
    t = rec.timestamps_ns
    return {
        "bytes": os.stat(path).st_size,
        "first_ns": int(t[0]) if len(t) else None,
        "last_ns": int(t[-1]) if len(t) else None,
        "camera_topic": rec.camera_topic,
        "steering_topic": rec.steering_topic,
    }
