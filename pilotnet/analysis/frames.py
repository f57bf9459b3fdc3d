"""A part's frames as batches of network inputs: decoding, the driver's steering, preprocessing.

This is the one place the analysis turns camera frames into network inputs
(`network_input`), so a model that brings its own preprocessing changes only this function.
A frame that cannot be decoded is kept as a row that says why (`error`), never dropped.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from pilotnet.analysis.job import Job, Part
from pilotnet.model.roi import Roi

_OPEN: OrderedDict = OrderedDict()  # path -> Recording, per process: a log is indexed once
_KEEP_OPEN = 4


@dataclass
class Batch:
    """Up to `batch_size` analysed frames of one part, in order."""

    frames: np.ndarray  # int64 (B,) frame numbers
    timestamps_ns: np.ndarray  # int64 (B,)
    steering: np.ndarray  # float64 (B,) the driver's 1/r aligned to each frame; NaN where none
    errors: list[str]  # (B,) '' or why the frame could not be read
    x: np.ndarray  # float32 (G, C, H, W): network inputs of the G frames without an error

    @property
    def good(self) -> np.ndarray:
        return np.array([not e for e in self.errors], bool)


def network_input(images: list[np.ndarray], roi: Roi, size=(66, 200), colour: str = "YUV"):
    """RGB frames -> the network's input tensor at the model's size and colour (its card): the
    analysis's only preprocessing call."""
    from pilotnet.model.preprocess import to_network_input

    return to_network_input(images, roi, tuple(size), colour)


def recording(path: str):
    """The log at `path`, opened once per process (the last few are kept open)."""
    from pilotnet.logs.reader import RecordingWarning, open_recording

    rec = _OPEN.get(path)
    if rec is None:
        with warnings.catch_warnings():
            # The command opened every log once already and reported its warnings there.
            warnings.simplefilter("ignore", RecordingWarning)
            rec = open_recording(path)
        _OPEN[path] = rec
        while len(_OPEN) > _KEEP_OPEN:
            _OPEN.popitem(last=False)[1].close()
    _OPEN.move_to_end(path)
    return rec


def _read(rec, i: int) -> tuple[np.ndarray | None, str]:
    from pilotnet.logs.reader import CorruptFrameError

    try:
        return rec.image(i), ""
    except CorruptFrameError as e:
        return None, str(e).split(": ", 1)[-1]


def iter_batches(job: Job, part: Part) -> Iterator[Batch]:
    """The part's frames (its warm-up frame first, if any) in batches of the settings' size."""
    log = job.logs[part.log]
    rec = recording(log.path)
    frames = part.frames(job.settings.every)
    first, last = frames[0], frames[-1]
    steering_all = rec.steering_range(first, last + 1)
    times = rec.timestamps_ns
    size = job.settings.batch_size
    for k in range(0, len(frames), size):
        chunk = frames[k : k + size]
        inputs, errors = [], []
        for i in chunk:  # preprocessed as decoded: a batch of camera frames is never held
            img, err = _read(rec, i)
            errors.append(err)
            if img is not None:
                inputs.append(
                    network_input([img], log.roi, job.model.input_size, job.model.colour).numpy()
                )
        x = np.concatenate(inputs) if inputs else np.zeros((0, 3, 1, 1), np.float32)
        yield Batch(
            frames=np.asarray(chunk, np.int64),
            timestamps_ns=np.asarray([times[i] for i in chunk], np.int64),
            steering=np.asarray([steering_all[i - first] for i in chunk], np.float64),
            errors=errors,
            x=x,
        )


def packed(batch: Batch) -> Batch:
    """The batch with inputs as uint8 when that is exact (smaller to send between processes)."""
    x = batch.x
    small = x.astype(np.uint8)
    if x.size and np.array_equal(small, x):
        return Batch(batch.frames, batch.timestamps_ns, batch.steering, batch.errors, small)
    return batch


def unpacked(batch: Batch) -> Batch:
    """The inverse of `packed`: float32 inputs again."""
    if batch.x.dtype == np.float32:
        return batch
    x = batch.x.astype(np.float32)
    return Batch(batch.frames, batch.timestamps_ns, batch.steering, batch.errors, x)
