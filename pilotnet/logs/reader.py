"""Read drive logs (MCAP from ROS 2, ROS 1 via `mcap convert`, the Foxglove SDK, JSON) as frames.

`open_recording(path)` finds the camera and steering topics by schema name; `pilotnet.logs.index`
lists every message from the MCAP message indexes without decompressing anything and reads one
message (uncompressed chunks) or one chunk (through a small cache) per frame. Files without
indexes, and logs cut short by a crash, are indexed by one scan over their complete chunks.

Damage is never read silently: a frame that cannot be trusted (its chunk fails its CRC, its index
entry points elsewhere, its image header is over `ReadLimits`) raises CorruptFrameError naming
it; what indexing lost or assumed is a RecordingWarning (also kept in `warnings`); a file that
contradicts itself is a RecordingError. `limits=ReadLimits(...)` raises the memory caps.

Steering is converted to the inverse turning radius 1/r (1/m, positive turns left, as PilotNet
predicts it) with a bicycle model, and aligned to each frame's time by linear interpolation.
"""

from __future__ import annotations

import base64
import json
import math
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pilotnet.errors import RecordingError
from pilotnet.logs.format import LABELS_TOPIC, METADATA_NAME, get_field, sniff_image_format
from pilotnet.logs.images import UnsupportedImageError, decode_image_message
from pilotnet.logs.index import McapIndex, TopicIndex, normalize_schema_name
from pilotnet.logs.limits import ReadLimits
from pilotnet.logs.steering import (
    STEERING_KINDS,
    STEERING_UNITS,
    UNIT_QUANTITY,
    SteeringSource,
    align_steering,
    guess_float_unit,
    json_steering,
    to_inverse_radius,
)
from pilotnet.logs.vehicle import CameraCalibration, Vehicle
from pilotnet.model.roi import Roi


class CorruptFrameError(RecordingError):
    """One frame cannot be decoded (bad image bytes, damaged chunk); its neighbours may be fine."""

    def __init__(self, message: str, index: int | None = None):
        super().__init__(message)
        self.index = index


class RecordingWarning(UserWarning):
    """Something was recovered or assumed while reading a log (truncation, steering units, ...)."""


# --- what the schema names mean ----------------------------------------------------------------


CAMERA_KINDS = {
    "foxglove/CompressedImage": "compressed",
    "foxglove/RawImage": "raw",
    "sensor_msgs/CompressedImage": "compressed",
    "sensor_msgs/Image": "raw",
}
CALIBRATION_KINDS = {"foxglove/CameraCalibration", "sensor_msgs/CameraInfo"}
# Topic names that mark an image topic as derived data rather than a camera.
_NOT_CAMERA_WORDS = ("label", "mask", "saliency", "depth", "seg", "overlay", "debug")
_PREFERRED_CAMERA_WORDS = ("front", "center", "centre")
# --- the recording -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """One camera frame: its log time, RGB pixels and the steering (1/m) aligned to it."""

    timestamp_ns: int
    image: np.ndarray  # uint8 (H, W, 3) RGB
    steering: float | None  # inverse turning radius 1/m, positive left; None where the log has none
    index: int = -1


class Recording:
    """A drive log opened for random access; use `open_recording`. See the module docstring."""

    def __init__(
        self,
        path: str | os.PathLike,
        camera_topic: str | None = None,
        steering_topic: str | None = None,
        *,
        steering_unit: str | None = None,
        vehicle: Vehicle | None = None,
        wheelbase_m: float | None = None,
        steering_ratio: float | None = None,
        max_gap_s: float = 0.5,
        cache_chunks: int = 8,
        limits: ReadLimits | None = None,
    ):
        self.path = Path(path)
        self.limits = limits or ReadLimits()
        self._steering_failures = 0
        self.warnings: list[str] = []
        self._max_gap_ns = int(max_gap_s * 1e9)
        self._open_args = dict(
            camera_topic=camera_topic,
            steering_topic=steering_topic,
            steering_unit=steering_unit,
            vehicle=vehicle,
            wheelbase_m=wheelbase_m,
            steering_ratio=steering_ratio,
            max_gap_s=max_gap_s,
            cache_chunks=cache_chunks,
            limits=limits,
        )
        if steering_unit is not None and steering_unit not in STEERING_UNITS:
            raise RecordingError(
                f"{self.path}: steering unit {steering_unit!r} is not one of {', '.join(STEERING_UNITS)}"
            )

        self._log = McapIndex(self.path, cache_chunks, warn=self._warn, limits=self.limits)
        self.notes: list[str] = self._log.notes  # one list: decoding adds notes later
        self.topics: dict[str, TopicIndex] = self._log.topics
        self.metadata: dict[str, dict[str, str]] = self._log.metadata
        self.truncated, self.indexed = self._log.truncated, self._log.indexed
        self.profile, self.library = self._log.profile, self._log.library
        try:
            self._pick_camera(camera_topic)
            self._pick_steering(steering_topic, steering_unit, vehicle, wheelbase_m, steering_ratio)
        except BaseException:
            self._log.close()
            raise
        self._steering_all: np.ndarray | None = None
        self._size: tuple[int, int] | None = None

    # --- choosing topics -------------------------------------------------------------------
    def _kind(self, topic: str) -> str | None:
        return CAMERA_KINDS.get(normalize_schema_name(self.topics[topic].schema_name))

    def _pick_camera(self, camera_topic: str | None) -> None:
        kinds = {t: k for t in self.topics if (k := self._kind(t)) is not None}
        cams = list(kinds)
        self.camera_topics = sorted(cams)
        meta = self.metadata.get(METADATA_NAME, {})
        if camera_topic is not None:
            if camera_topic not in self.topics:
                raise RecordingError(
                    f"{self.path}: no topic {camera_topic}; camera topics: {', '.join(self.camera_topics) or 'none'}"
                )
            if camera_topic not in cams:
                raise RecordingError(
                    f"{self.path}: topic {camera_topic} carries {self.topics[camera_topic].schema_name!r}, not images"
                )
            chosen, why = camera_topic, "as asked"
        elif not cams:
            listing = ", ".join(
                f"{t} ({i.schema_name or 'no schema'})" for t, i in sorted(self.topics.items())
            )
            what = (
                "truncated before its first complete chunk"
                if self.truncated and not self.topics
                else "no camera topic"
            )
            raise RecordingError(
                f"{self.path}: {what}" + (f"; topics: {listing}" if listing else " and no messages")
            )
        elif meta.get("camera_topic") in cams:
            chosen, why = meta["camera_topic"], "named in the log's metadata"
        elif meta.get("camera_topic") in self.topics:
            # Another image topic (the labels) must not stand in for the camera unnoticed.
            t = meta["camera_topic"]
            raise RecordingError(
                f"{self.path}: the camera topic {t} named in the log's metadata carries "
                f"{self.topics[t].schema_name or 'no readable schema'!r}, not images"
            )
        else:

            def rank(t: str) -> tuple:
                low = t.lower()
                return (
                    not any(w in low for w in _PREFERRED_CAMERA_WORDS),
                    any(w in low for w in _NOT_CAMERA_WORDS),
                    -len(self.topics[t]),
                    t,
                )

            chosen = min(cams, key=rank)
            why = (
                "the only camera"
                if len(cams) == 1
                else f"preferred among {len(cams)} cameras (front/center name, most frames)"
            )
        self.camera_topic = chosen
        self.camera_choice = why
        if len(cams) > 1:
            self.notes.append(
                f"camera {chosen}: {why}; others: {', '.join(c for c in self.camera_topics if c != chosen)}"
            )
        self._camera = self.topics[chosen]
        self._camera_kind = kinds[chosen]
        if len(self._camera) == 0:
            raise RecordingError(f"{self.path}: camera topic {chosen} has no messages")
        if self.truncated:
            self._warn(
                f"truncated log (no summary or footer): recovered {len(self._camera)} frames of {chosen} "
                f"from {len(self._log.chunks)} complete chunks"
            )

    def _steering_kind(self, topic: str) -> str | None:
        idx = self.topics[topic]
        kind = STEERING_KINDS.get(normalize_schema_name(idx.schema_name))
        low = topic.lower()
        named = "steer" in low or "curvature" in low
        if kind == "float" and not named:
            return None
        if kind is None and idx.message_encoding == "json" and named:
            return "json"
        return kind

    def _pick_steering(
        self, steering_topic, steering_unit, vehicle, wheelbase_m, steering_ratio
    ) -> None:
        meta = self.metadata.get(METADATA_NAME, {})
        kinds = {t: k for t in self.topics if (k := self._steering_kind(t)) is not None}
        candidates = list(kinds)
        self.steering_topics = sorted(candidates)
        if steering_topic is not None:
            if steering_topic not in self.topics:
                raise RecordingError(
                    f"{self.path}: no topic {steering_topic}; steering topics: {', '.join(self.steering_topics) or 'none'}"
                )
            chosen = steering_topic
        elif meta.get("steering_topic") in candidates:
            chosen = meta["steering_topic"]
        elif candidates:
            order = ["pilotnet", "ackermann_stamped", "ackermann", "dbw", "float", "json"]
            chosen = min(
                candidates,
                key=lambda t: (order.index(kinds[t]), -len(self.topics[t]), t),
            )
        else:
            chosen = None
        self.steering_topic = chosen
        self._steering_idx = self.topics[chosen] if chosen else None
        self.steering_source: SteeringSource | None = None
        self.vehicle = self._vehicle(vehicle, wheelbase_m, steering_ratio)
        if chosen is None:
            return
        kind = self._steering_kind(chosen) or (
            "json" if self.topics[chosen].message_encoding == "json" else "float"
        )
        self._steering_kind_chosen = kind
        schema = self.topics[chosen].schema_name or "no schema"
        assumptions: list[str] = []
        if kind == "pilotnet":
            unit = "1/m"
        elif kind in ("ackermann_stamped", "ackermann"):
            unit = "road_wheel_rad"
        elif kind == "dbw":
            unit = "steering_wheel_rad"
        elif kind == "float":
            unit = steering_unit or guess_float_unit(chosen)
            if steering_unit is None:
                assumptions.append(
                    f"{chosen} holds a bare number: assumed {UNIT_QUANTITY[unit]} from its name"
                )
        else:
            unit = steering_unit or "json"
        if steering_unit is not None and kind not in ("float", "json"):
            assumptions.append(f"steering unit {steering_unit!r} ignored: {schema} defines its own")
        self._steering_unit = unit
        quantity = UNIT_QUANTITY.get(
            unit,
            "JSON fields (inverse_turning_radius, curvature, road_wheel_angle, steering_wheel_angle or steering_angle)",
        )
        uses_vehicle = unit not in ("1/m",)
        if uses_vehicle and self.vehicle.assumed:
            assumptions.append(f"vehicle not in the log: {self.vehicle.describe()}")
        self.steering_source = SteeringSource(
            chosen,
            schema,
            quantity,
            vehicle=self.vehicle if uses_vehicle else None,
            assumptions=assumptions,
        )
        for a in assumptions:
            self.notes.append(a)

    def _vehicle(self, vehicle, wheelbase_m, steering_ratio) -> Vehicle:
        if vehicle is not None:
            return vehicle
        base = Vehicle()
        meta = self.metadata.get(METADATA_NAME, {})
        if "vehicle" in meta:
            try:
                base = Vehicle.from_dict(json.loads(meta["vehicle"]))
            except (ValueError, TypeError):
                self._warn(
                    f"metadata vehicle {meta['vehicle'][:80]!r} is not readable; using defaults"
                )
        else:
            for rec in self.metadata.values():
                wb = rec.get("wheelbase_m") or rec.get("wheelbase")
                sr = rec.get("steering_ratio")
                if wb or sr:
                    try:
                        base = Vehicle(
                            float(wb or base.wheelbase_m),
                            float(sr or base.steering_ratio),
                            "from metadata",
                            False,
                        )
                    except ValueError:
                        pass
                    break
        if wheelbase_m is not None or steering_ratio is not None:
            base = Vehicle(
                float(wheelbase_m or base.wheelbase_m),
                float(steering_ratio or base.steering_ratio),
                "from arguments",
                False,
            )
        return base

    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        warnings.warn(f"{self.path}: {text}", RecordingWarning, stacklevel=4)

    # --- the public API --------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._camera)

    @property
    def timestamps_ns(self) -> np.ndarray:
        """int64 (N,) log time of every frame."""
        return self._camera.times_ns

    @property
    def duration_s(self) -> float:
        t = self._camera.times_ns
        return float(t[-1] - t[0]) / 1e9 if t.size > 1 else 0.0

    @property
    def fps(self) -> float:
        """Frame rate from the median frame interval (robust to dropped frames); 0 for one frame."""
        t = self._camera.times_ns
        if t.size < 2:
            return 0.0
        d = float(np.median(np.diff(t)))
        return 1e9 / d if d > 0 else 0.0

    def _frame_size(self) -> tuple[int, int]:
        if self._size is None:
            first: CorruptFrameError | None = None
            for i in range(min(len(self), 20)):
                try:
                    img = self.image(i)
                except CorruptFrameError as e:
                    first = first or e
                    continue
                self._size = (img.shape[1], img.shape[0])
                break
            else:
                reason = str(first).split(" is corrupt: ", 1)[-1] if first else "no frames"
                raise RecordingError(
                    f"{self.path}: none of the first frames of {self.camera_topic} decodes "
                    f"(frame {first.index if first else 0}: {reason})"
                )
        return self._size

    @property
    def width(self) -> int:
        return self._frame_size()[0]

    @property
    def height(self) -> int:
        return self._frame_size()[1]

    @property
    def roi(self) -> Roi | None:
        """The region of interest stored in the log's metadata, if any."""
        text = self.metadata.get(METADATA_NAME, {}).get("roi")
        if not text:
            return None
        try:
            return Roi(**json.loads(text))
        except (ValueError, TypeError):
            return None

    @property
    def calibration(self) -> CameraCalibration | None:
        """Camera intrinsics: the log's metadata, else its first CameraCalibration / CameraInfo."""
        text = self.metadata.get(METADATA_NAME, {}).get("calibration")
        if text:
            try:
                return CameraCalibration.from_dict(json.loads(text))
            except (ValueError, TypeError):
                pass
        for _topic, idx in sorted(self.topics.items()):
            if normalize_schema_name(idx.schema_name) in CALIBRATION_KINDS and len(idx):
                try:
                    _, m = self._log.message(idx, 0)
                    k = list(get_field(m, "K", None) or get_field(m, "k", None) or [])
                    d = list(get_field(m, "D", None) or get_field(m, "d", None) or [])
                    return CameraCalibration(
                        int(get_field(m, "width", 0)),
                        int(get_field(m, "height", 0)),
                        tuple(float(x) for x in k),
                        tuple(float(x) for x in d),
                        str(get_field(m, "distortion_model", "") or "plumb_bob"),
                    )
                except Exception:
                    continue
        return None

    def image(self, i: int) -> np.ndarray:
        """uint8 (H, W, 3) RGB pixels of frame i."""
        return self._image(self._camera, self._camera_kind, self._check(i), unchanged=False)

    def encoded_image(self, i: int) -> bytes | None:
        """Frame i's JPEG/PNG/WebP bytes exactly as stored, or None for raw pixel messages.

        Lets a copy of the log keep the camera frames bit for bit instead of re-encoding them.
        """
        j = self._check(i)
        if self._camera_kind != "compressed":
            return None
        msg = self._message(self._camera, j)
        data = get_field(msg, "data", b"")
        data = base64.b64decode(data) if isinstance(data, str) else bytes(data)
        return data if sniff_image_format(data) else None

    def _check(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range: {self.path} has {n} frames")
        return i % n

    def _image(self, idx: TopicIndex, kind: str, j: int, unchanged: bool) -> np.ndarray:
        msg = self._message(idx, j)
        try:
            return decode_image_message(kind, msg, unchanged, self.limits.max_image_pixels)
        except UnsupportedImageError as e:
            raise RecordingError(f"{self.path}: {idx.topic}: {e}") from None
        except Exception as e:
            raise self._corrupt(idx, j, e) from None

    def _message(self, idx: TopicIndex, j: int) -> Any:
        """Message j of a topic, decoded; CorruptFrameError naming it when it cannot be read."""
        try:
            return self._log.message(idx, j)[1]
        except RecordingError:
            raise
        except Exception as e:
            raise self._corrupt(idx, j, e) from None

    def _corrupt(self, idx: TopicIndex, j: int, e: BaseException) -> CorruptFrameError:
        t = int(idx.times_ns[j])
        reason = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
        what = "frame" if idx is self._camera else "message"
        return CorruptFrameError(
            f"{self.path}: {what} {j} of {idx.topic} (t={t} ns) is corrupt: {reason}", j
        )

    def __getitem__(self, i: int) -> Frame:
        i = self._check(i)
        return Frame(int(self._camera.times_ns[i]), self.image(i), self.steering_at(i), i)

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(
        self, start: int = 0, stop: int | None = None, step: int = 1, skip_corrupt: bool = False
    ) -> Iterator[Frame]:
        """Frames in time order; with `skip_corrupt`, damaged frames are left out with a warning."""
        stop = len(self) if stop is None else min(stop, len(self))
        steering = self.steering_range(start, stop) if self.steering_topic else None
        for i in range(start, stop, step):
            try:
                img = self.image(i)
            except CorruptFrameError as e:
                if not skip_corrupt:
                    raise
                self._warn(str(e).split(": ", 1)[-1])
                continue
            s = steering[i - start] if steering is not None else math.nan
            s = None if math.isnan(s) else float(s)
            yield Frame(int(self._camera.times_ns[i]), img, s, i)

    # --- steering --------------------------------------------------------------------------
    def _steering_value(self, msg: Any) -> float:
        kind, unit, v = self._steering_kind_chosen, self._steering_unit, self.vehicle
        if kind == "pilotnet":
            return float(get_field(msg, "inverse_turning_radius"))
        if kind == "ackermann_stamped":
            return to_inverse_radius(float(msg.drive.steering_angle), unit, v)
        if kind == "ackermann":
            return to_inverse_radius(float(get_field(msg, "steering_angle")), unit, v)
        if kind == "dbw":
            return to_inverse_radius(float(get_field(msg, "steering_wheel_angle")), unit, v)
        if kind == "float":
            return to_inverse_radius(float(get_field(msg, "data")), unit, v)
        found = json_steering(msg)
        if found is None:
            if isinstance(msg, dict) and isinstance(msg.get("data"), (int, float)):
                found = float(msg["data"]), guess_float_unit(self.steering_topic or "")
            else:
                return math.nan
        value, u = found
        return to_inverse_radius(value, u if unit == "json" else unit, v)

    def _steering_sample(self, idx: TopicIndex, j: int) -> float:
        """Steering message j of `idx`, the steering topic's index, in 1/m (NaN when unreadable)."""
        try:
            _, msg = self._log.message(idx, j)
            return self._steering_value(msg)
        except RecordingError:
            raise
        except Exception as e:
            self._steering_failed(j, e)
            return math.nan

    def _steering_failed(self, j: int, e: BaseException) -> None:
        """A steering message that does not read is missing steering, and is said to be."""
        self._steering_failures += 1
        if self._steering_failures <= 10:
            reason = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
            self._warn(
                f"steering message {j} of {self.steering_topic} is unreadable ({reason}); "
                "its frames get no steering from it"
                + ("; further failures are not listed" if self._steering_failures == 10 else "")
            )

    def steering_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(times int64 (M,), 1/r float64 (M,)) of every steering message, at its own rate."""
        if self._steering_idx is None:
            return np.zeros(0, np.int64), np.zeros(0)
        idx = self._steering_idx
        vals = np.array([self._steering_sample(idx, j) for j in range(len(idx))], np.float64)
        return idx.times_ns, vals

    @property
    def steering(self) -> np.ndarray:
        """float64 (N,) steering aligned to every frame, 1/m; NaN where the log has none."""
        if self._steering_all is None:
            if self._steering_idx is None:
                self._steering_all = np.full(len(self), np.nan)
            else:
                t, v = self.steering_samples()
                self._steering_all = align_steering(self._camera.times_ns, t, v, self._max_gap_ns)
        return self._steering_all

    def steering_range(self, start: int, stop: int) -> np.ndarray:
        """float64 (stop - start,) steering of frames start..stop-1, reading only the samples
        around them (the whole-log array when it is already computed)."""
        start, stop = max(0, start), min(len(self), stop)
        if stop <= start:
            return np.zeros(0)
        if self._steering_all is not None or self._steering_idx is None:
            return self.steering[start:stop]
        idx, t = self._steering_idx, self._camera.times_ns[start:stop]
        j0 = max(0, int(np.searchsorted(idx.times_ns, t[0], side="right")) - 2)
        j1 = min(len(idx), int(np.searchsorted(idx.times_ns, t[-1], side="right")) + 2)
        vals = np.array([self._steering_sample(idx, j) for j in range(j0, j1)], np.float64)
        return align_steering(t, idx.times_ns[j0:j1], vals, self._max_gap_ns)

    def steering_at(self, i: int) -> float | None:
        """Steering (1/m) aligned to frame i; reads only the two samples around it."""
        i = self._check(i)
        if self._steering_idx is None:
            return None
        if self._steering_all is not None:
            s = self._steering_all[i]
            return None if math.isnan(s) else float(s)
        idx, t = self._steering_idx, int(self._camera.times_ns[i])
        j = int(np.searchsorted(idx.times_ns, t, side="right"))
        near = [x for x in (j - 2, j - 1, j, j + 1) if 0 <= x < len(idx)]
        vals = [self._steering_sample(idx, x) for x in near]
        s = align_steering(np.array([t]), idx.times_ns[near], np.array(vals), self._max_gap_ns)[0]
        return None if math.isnan(s) else float(s)

    # --- other topics ----------------------------------------------------------------------
    def message_index(self, topic: str, i: int, tolerance_s: float | None = None) -> int | None:
        """Index of the message on `topic` nearest in time to frame i; None if none is within
        `tolerance_s` (default: one frame interval)."""
        if topic not in self.topics:
            raise RecordingError(
                f"{self.path}: no topic {topic}; topics: {', '.join(sorted(self.topics))}"
            )
        idx = self.topics[topic]
        if len(idx) == 0:
            return None
        t = int(self._camera.times_ns[self._check(i)])
        j = idx.nearest(t)
        tol = tolerance_s if tolerance_s is not None else (1.0 / self.fps if self.fps > 0 else 0.0)
        if abs(int(idx.times_ns[j]) - t) > tol * 1e9 + 0.5:
            return None
        return j

    def image_at(
        self, topic: str, i: int, *, unchanged: bool = True, tolerance_s: float | None = None
    ) -> np.ndarray | None:
        """The image on another topic (labels, masks, a second camera) aligned to frame i, or None.

        `unchanged` (default) keeps it as stored: a mono label PNG stays (H, W) with its class ids."""
        kind = CAMERA_KINDS.get(
            normalize_schema_name(self.topics.get(topic, self._camera).schema_name)
        )
        if topic in self.topics and kind is None:
            raise RecordingError(
                f"{self.path}: topic {topic} carries {self.topics[topic].schema_name!r}, not images"
            )
        j = self.message_index(topic, i, tolerance_s)
        if j is None:
            return None
        assert kind is not None  # a topic not in the log was refused by message_index
        return self._image(self.topics[topic], kind, j, unchanged)

    def labels(self, i: int) -> np.ndarray | None:
        """Ground-truth label image of frame i (synthetic drives), as stored; None without labels."""
        topic = self.metadata.get(METADATA_NAME, {}).get("labels_topic", LABELS_TOPIC)
        if topic not in self.topics:
            return None
        return self.image_at(topic, i, tolerance_s=0.0)

    def message_at(self, topic: str, i: int, tolerance_s: float | None = None) -> Any | None:
        """The decoded message on `topic` aligned to frame i (a dict for JSON), or None."""
        j = self.message_index(topic, i, tolerance_s)
        if j is None:
            return None
        return self._message(self.topics[topic], j)

    def info(self) -> dict:
        """What `pilotnet info` prints: frames, topics, size, duration, rate, steering and assumptions."""
        s = self.steering_source
        return {
            "path": str(self.path),
            "frames": len(self),
            "camera_topic": self.camera_topic,
            "camera_topics": self.camera_topics,
            "steering_topic": self.steering_topic,
            "width": self.width,
            "height": self.height,
            "duration_s": round(self.duration_s, 6),
            "fps": round(self.fps, 6),
            "steering_unit": "1/m (inverse turning radius, positive left)" if s else None,
            "steering_source": s.describe() if s else None,
            "assumptions": list(s.assumptions) if s else [],
            "roi": self.roi.to_dict() if self.roi else None,
            "indexed": self.indexed,
            "truncated": self.truncated,
            "profile": self.profile,
            "library": self.library,
            "topics": {
                t: {"schema": i.schema_name, "messages": len(i)}
                for t, i in sorted(self.topics.items())
            },
            "notes": list(self.notes),
            "warnings": list(self.warnings),
        }

    # --- lifetime --------------------------------------------------------------------------
    def close(self) -> None:
        self._log.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __reduce__(self):
        # Worker processes (a DataLoader) reopen the file rather than sharing a descriptor.
        return (_reopen, (str(self.path), self._open_args))

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, {len(self)} frames of {self.camera_topic}, steering {self.steering_topic})"


def _reopen(path: str, kwargs: dict) -> Recording:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        return Recording(path, **kwargs)


def open_recording(
    path: str | os.PathLike,
    camera_topic: str | None = None,
    steering_topic: str | None = None,
    **kwargs: Any,
) -> Recording:
    """Open a drive log for random access; see `Recording` for the keyword arguments."""
    return Recording(path, camera_topic, steering_topic, **kwargs)
