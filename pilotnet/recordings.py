"""Read drive logs (MCAP from ROS 2, ROS 1 via `mcap convert`, the Foxglove SDK, JSON) as frames.

`open_recording(path)` finds the camera and steering topics by schema name, builds a frame index
from the MCAP message indexes without decompressing anything, and then reads one chunk (or, for
uncompressed chunks, one message) per frame through a small cache. Files without indexes, and
logs cut short by a crash, are indexed by one scan over their complete chunks instead.

Steering is converted to the inverse turning radius 1/r (1/m, positive turns left, as PilotNet
predicts it) with a bicycle model, and aligned to each frame's time by linear interpolation.
"""

from __future__ import annotations

import base64
import json
import math
import os
import struct
import threading
import warnings
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Metadata, Schema
from mcap.stream_reader import MAGIC_SIZE
from mcap.summary import Summary

from pilotnet.errors import RecordingError
from pilotnet.preprocess import Roi
from pilotnet.recording_writer import LABELS_TOPIC, METADATA_NAME, sniff_image_format
from pilotnet.vehicle import (
    CameraCalibration,
    Vehicle,
    road_wheel_to_inverse_radius,
    steering_wheel_to_inverse_radius,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_FIXED = (
    8 + 8 + 8 + 4
)  # start time, end time, uncompressed size, crc; then the compression string


class CorruptFrameError(RecordingError):
    """One frame cannot be decoded (bad image bytes, damaged chunk); its neighbours may be fine."""

    def __init__(self, message: str, index: int | None = None):
        super().__init__(message)
        self.index = index


class UnsupportedImageError(ValueError):
    """An image encoding this reader does not decode (not damage: every frame of the topic has it)."""


class RecordingWarning(UserWarning):
    """Something was recovered or assumed while reading a log (truncation, steering units, ...)."""


# --- what the schema names mean ----------------------------------------------------------------


def normalize_schema_name(name: str) -> str:
    """'sensor_msgs/msg/Image', 'sensor_msgs/Image', 'sensor_msgs::msg::Image' -> 'sensor_msgs/Image'."""
    n = name.replace("::", "/").replace(".", "/")
    parts = [p for p in n.split("/") if p and p != "msg"]
    return "/".join(parts)


CAMERA_KINDS = {
    "foxglove/CompressedImage": "compressed",
    "foxglove/RawImage": "raw",
    "sensor_msgs/CompressedImage": "compressed",
    "sensor_msgs/Image": "raw",
}
STEERING_KINDS = {
    "pilotnet/Steering": "pilotnet",
    "ackermann_msgs/AckermannDriveStamped": "ackermann_stamped",
    "ackermann_msgs/AckermannDrive": "ackermann",
    "dbw_mkz_msgs/SteeringReport": "dbw",
    "std_msgs/Float32": "float",
    "std_msgs/Float64": "float",
}
# ros2msg definitions of the common types, for logs whose schema the ROS 2 decoder cannot read
# (ros2idl, as some recorders write): the CDR bytes are the same whichever way the type was defined.
_SEP = "=" * 80 + "\n"
_ROS2_HEADER = (
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + _SEP
    + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)
BUILTIN_ROS2_MSGDEFS = {
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n"
    + _SEP
    + _ROS2_HEADER,
    "sensor_msgs/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + _SEP + _ROS2_HEADER,
    "ackermann_msgs/AckermannDriveStamped": "std_msgs/Header header\nackermann_msgs/AckermannDrive drive\n"
    + _SEP
    + "MSG: ackermann_msgs/AckermannDrive\nfloat32 steering_angle\nfloat32 steering_angle_velocity\n"
    "float32 speed\nfloat32 acceleration\nfloat32 jerk\n" + _SEP + _ROS2_HEADER,
    "std_msgs/Float32": "float32 data\n",
    "std_msgs/Float64": "float64 data\n",
}
CALIBRATION_KINDS = {"foxglove/CameraCalibration", "sensor_msgs/CameraInfo"}
# Topic names that mark an image topic as derived data rather than a camera.
_NOT_CAMERA_WORDS = ("label", "mask", "saliency", "depth", "seg", "overlay", "debug")
_PREFERRED_CAMERA_WORDS = ("front", "center", "centre")
STEERING_UNITS = (
    "1/m",
    "road_wheel_rad",
    "road_wheel_deg",
    "steering_wheel_rad",
    "steering_wheel_deg",
)


def _get(msg: Any, name: str, default: Any = None) -> Any:
    if isinstance(msg, dict):
        return msg.get(name, default)
    return getattr(msg, name, default)


# --- decoding ----------------------------------------------------------------------------------


class JsonDecoderFactory(DecoderFactory):
    """Decodes JSON messages to dicts (the mcap package has no JSON decoder factory)."""

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        decode = json.JSONDecoder().decode
        return lambda data: decode(bytes(data).decode("utf-8"))


def _decoder_factories() -> list[DecoderFactory]:
    """Fresh factories for one file: they cache by schema id, which only means something per file."""
    from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
    from mcap_ros1.decoder import DecoderFactory as Ros1Factory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    return [ProtobufFactory(), Ros2Factory(), Ros1Factory(), JsonDecoderFactory()]


def decode_compressed(data: bytes | str, unchanged: bool = False) -> np.ndarray:
    """JPEG/PNG/WebP bytes (or base64 text, as Foxglove JSON has them) -> uint8 RGB (H, W, 3).

    `unchanged` keeps the stored channels (mono stays (H, W), 16-bit PNG stays uint16): label images.
    """
    if isinstance(data, str):
        data = base64.b64decode(data)
    data = bytes(data)
    fmt = sniff_image_format(data)
    if fmt is None:
        raise ValueError(f"image data ({len(data)} bytes) is not JPEG, PNG or WebP")
    flag = cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR_RGB
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise ValueError(f"{fmt} data ({len(data)} bytes) does not decode (damaged or truncated)")
    if unchanged and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


_RAW_CHANNELS = {
    "rgb8": 3,
    "bgr8": 3,
    "8UC3": 3,
    "rgba8": 4,
    "bgra8": 4,
    "mono8": 1,
    "8UC1": 1,
    "mono16": 2,
    "16UC1": 2,
}


def decode_raw(
    encoding: str,
    width: int,
    height: int,
    step: int,
    data: bytes,
    big_endian: bool = False,
    unchanged: bool = False,
) -> np.ndarray:
    """A raw image message (rgb8, bgr8, rgba8, bgra8, mono8, mono16) -> uint8 RGB (H, W, 3)."""
    if encoding not in _RAW_CHANNELS:
        raise UnsupportedImageError(
            f"raw image encoding {encoding!r} is not supported (rgb8, bgr8, rgba8, bgra8, mono8, mono16)"
        )
    bpp = _RAW_CHANNELS[encoding]
    step = step or width * bpp
    buf = np.frombuffer(bytes(data), np.uint8)
    if (
        width <= 0
        or height <= 0
        or step < width * bpp
        or buf.size < step * (height - 1) + width * bpp
    ):
        raise ValueError(
            f"{encoding} image {width}x{height} (step {step}) needs more than {buf.size} bytes"
        )
    if buf.size < step * height:
        buf = np.concatenate([buf, np.zeros(step * height - buf.size, np.uint8)])
    rows = buf[: step * height].reshape(height, step)[:, : width * bpp]
    if encoding in ("mono16", "16UC1"):
        img16 = (
            rows.copy()
            .view(">u2" if big_endian else "<u2")
            .reshape(height, width)
            .astype(np.uint16)
        )
        if unchanged:
            return img16
        mono = (img16 >> 8).astype(np.uint8)
        return np.repeat(mono[:, :, None], 3, axis=2)
    img = rows.reshape(height, width, bpp) if bpp > 1 else rows.reshape(height, width)
    if unchanged and encoding in ("rgb8", "rgba8", "mono8", "8UC1"):
        return img.copy()
    if encoding in ("rgb8",):
        return img.copy()
    if encoding in ("bgr8", "8UC3"):
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if encoding == "rgba8":
        return cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)
    if encoding == "bgra8":
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA if unchanged else cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)


def decode_image_message(kind: str, msg: Any, unchanged: bool = False) -> np.ndarray:
    """A decoded camera message of a CAMERA_KINDS kind -> uint8 image."""
    if kind == "compressed":
        return decode_compressed(_get(msg, "data", b""), unchanged)
    data = _get(msg, "data", b"")
    if isinstance(data, str):
        data = base64.b64decode(data)
    return decode_raw(
        str(_get(msg, "encoding", "")),
        int(_get(msg, "width", 0)),
        int(_get(msg, "height", 0)),
        int(_get(msg, "step", 0)),
        data,
        bool(_get(msg, "is_bigendian", False)),
        unchanged,
    )


# --- steering ----------------------------------------------------------------------------------


def align_steering(
    frame_times_ns: np.ndarray, sample_times_ns: np.ndarray, values: np.ndarray, max_gap_ns: int
) -> np.ndarray:
    """Steering at each frame time: linear interpolation between the samples before and after;
    NaN where those two are more than `max_gap_ns` apart, or beyond the ends by more than half of it.
    A frame at exactly a sample's time takes that sample.
    """
    t = np.asarray(frame_times_ns, np.int64)
    out = np.full(t.shape, np.nan)
    st = np.asarray(sample_times_ns, np.int64)
    v = np.asarray(values, np.float64)
    keep = np.isfinite(v)
    st, v = st[keep], v[keep]
    if st.size == 0:
        return out
    order = np.argsort(st, kind="stable")
    st, v = st[order], v[order]
    j = np.searchsorted(st, t, side="right")  # st[j-1] <= t < st[j]
    inside = (j > 0) & (j < st.size)
    jj = np.clip(j, 1, max(st.size - 1, 1))
    t0, t1 = st[jj - 1], st[np.minimum(jj, st.size - 1)]
    gap = (t1 - t0).astype(np.float64)
    w = np.where(gap > 0, (t - t0) / np.where(gap > 0, gap, 1.0), 0.0)
    interp = v[jj - 1] + w * (v[np.minimum(jj, st.size - 1)] - v[jj - 1])
    ok = inside & (gap <= max_gap_ns)
    out[ok] = interp[ok]
    # A frame logged at the very time of a sample takes that sample, whatever the gaps around it.
    exact = (j > 0) & (st[np.maximum(j - 1, 0)] == t)
    out[exact] = v[np.maximum(j - 1, 0)][exact]
    # At the ends (and exactly on the last sample) hold the nearest sample for half a gap.
    half = max_gap_ns / 2
    before = j == 0
    out[before & (st[0] - t <= half)] = v[0]
    after = j == st.size
    out[after & (t - st[-1] <= half)] = v[-1]
    return out


@dataclass
class SteeringSource:
    """Where a recording's steering comes from and how it became 1/r."""

    topic: str
    schema: str
    quantity: str  # what the log stores, e.g. "road-wheel angle (rad)"
    unit: str = "1/m"
    vehicle: Vehicle | None = None  # the bicycle model used, None when the log stores 1/r
    assumptions: list[str] = field(default_factory=list)

    def describe(self) -> str:
        s = f"{self.topic} ({self.schema}): {self.quantity}"
        if self.unit != "1/m" or not self.quantity.startswith("inverse"):
            s += " -> inverse turning radius (1/m)"
        if self.vehicle is not None:
            s += f" via {self.vehicle.describe()}"
        return s


def _guess_float_unit(topic: str) -> str:
    t = topic.lower()
    if "curvature" in t or "radius" in t or "inverse" in t:
        return "1/m"
    if "steering_wheel" in t or "wheel_angle" in t and "road" not in t:
        return "steering_wheel_rad"
    return "road_wheel_rad"


_UNIT_QUANTITY = {
    "1/m": "inverse turning radius (1/m)",
    "road_wheel_rad": "road-wheel angle (rad)",
    "road_wheel_deg": "road-wheel angle (deg)",
    "steering_wheel_rad": "steering-wheel angle (rad)",
    "steering_wheel_deg": "steering-wheel angle (deg)",
}


def _to_inverse_radius(value: float, unit: str, vehicle: Vehicle) -> float:
    if unit == "1/m":
        return float(value)
    if unit.endswith("_deg"):
        value = math.radians(value)
    if unit.startswith("road_wheel"):
        return float(road_wheel_to_inverse_radius(value, vehicle.wheelbase_m))
    return float(steering_wheel_to_inverse_radius(value, vehicle))


def _json_steering(msg: dict) -> tuple[float, str] | None:
    """(value, unit) from a JSON steering message, by its keys."""
    if not isinstance(msg, dict):
        return None
    for key, unit in (
        ("inverse_turning_radius", "1/m"),
        ("curvature", "1/m"),
        ("road_wheel_angle", "road_wheel_rad"),
        ("steering_wheel_angle", "steering_wheel_rad"),
        ("steering_angle", "road_wheel_rad"),
    ):
        if isinstance(msg.get(key), (int, float)):
            return float(msg[key]), unit
    if isinstance(msg.get("drive"), dict):
        return _json_steering(msg["drive"])
    return None


# --- the index ---------------------------------------------------------------------------------


@dataclass
class _ChunkInfo:
    start: int  # file offset of the chunk record
    length: int  # whole record, opcode and length included
    compression: str
    uncompressed_size: int
    records_offset: int  # file offset of the first record inside (meaningful when uncompressed)


@dataclass
class TopicIndex:
    """Every message of one topic, in log-time order: where it lies and when it was logged."""

    topic: str
    schema_name: str
    message_encoding: str
    times_ns: np.ndarray  # int64 (N,)
    chunk: np.ndarray  # int32 (N,), -1 for a message outside any chunk
    offset: np.ndarray  # int64 (N,), in the uncompressed chunk, or in the file when chunk is -1

    def __len__(self) -> int:
        return int(self.times_ns.size)

    def nearest(self, t_ns: int) -> int:
        """Index of the message closest in time to t_ns (ties: the earlier)."""
        j = int(np.searchsorted(self.times_ns, t_ns))
        if j == 0:
            return 0
        if j >= self.times_ns.size:
            return self.times_ns.size - 1
        return j - 1 if t_ns - self.times_ns[j - 1] <= self.times_ns[j] - t_ns else j


class _IndexBuilder:
    """Collects (channel, log time, chunk, offset) rows, then sorts them per topic."""

    def __init__(self) -> None:
        self.parts: dict[int, list[tuple[np.ndarray, np.ndarray, int]]] = {}

    def add(self, channel_id: int, times: np.ndarray, offsets: np.ndarray, chunk: int) -> None:
        self.parts.setdefault(channel_id, []).append((times, offsets, chunk))

    def build(
        self, channels: dict[int, Channel], schemas: dict[int, Schema]
    ) -> dict[str, TopicIndex]:
        by_topic: dict[str, list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]] = {}
        for cid, parts in self.parts.items():
            ch = channels.get(cid)
            if ch is None:
                continue
            t = np.concatenate([p[0] for p in parts]).astype(np.int64)
            o = np.concatenate([p[1] for p in parts]).astype(np.int64)
            c = np.concatenate([np.full(p[0].size, p[2], np.int32) for p in parts])
            by_topic.setdefault(ch.topic, []).append((cid, t, o, c))
        out = {}
        for topic, rows in by_topic.items():
            t = np.concatenate([r[1] for r in rows])
            o = np.concatenate([r[2] for r in rows])
            c = np.concatenate([r[3] for r in rows])
            # Log-time order; ties keep file order (chunk, then offset).
            order = np.lexsort((o, c, t))
            cid = rows[0][0]
            ch = channels[cid]
            schema = schemas.get(ch.schema_id)
            out[topic] = TopicIndex(
                topic,
                schema.name if schema else "",
                ch.message_encoding,
                t[order],
                c[order],
                o[order],
            )
        return out


def _read_exact(fd: int, size: int, offset: int) -> bytes:
    data = os.pread(fd, size, offset)
    while len(data) < size:
        more = os.pread(fd, size - len(data), offset + len(data))
        if not more:
            break
        data += more
    return data


def _decompress(chunk: Chunk | _ChunkInfo, data: bytes, uncompressed_size: int) -> bytes:
    if chunk.compression == "":
        return data
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise McapError(f"unsupported chunk compression {chunk.compression!r}")


def _parse_chunk_record(body: bytes) -> Chunk:
    return Chunk.read(ReadDataStream(BytesIO(body)))


def _walk_records(buf: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, offset of the record, body length) for each complete record in a buffer."""
    pos, end = 0, len(buf)
    while pos + 9 <= end:
        op, length = _RECORD_HEADER.unpack_from(buf, pos)
        if pos + 9 + length > end:
            return
        yield op, pos, length
        pos += 9 + length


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
    ):
        self.path = Path(path)
        self.warnings: list[str] = []
        self.notes: list[str] = []
        self.truncated = False
        self._lock = threading.Lock()
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._cache_size = max(1, int(cache_chunks))
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._size_hint: dict[str, int] = {}
        self._factories = _decoder_factories()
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
        )
        if steering_unit is not None and steering_unit not in STEERING_UNITS:
            raise RecordingError(
                f"{self.path}: steering unit {steering_unit!r} is not one of {', '.join(STEERING_UNITS)}"
            )

        self._fd = self._open_file()
        try:
            self._index()
            self._pick_camera(camera_topic)
            self._pick_steering(steering_topic, steering_unit, vehicle, wheelbase_m, steering_ratio)
        except BaseException:
            os.close(self._fd)
            self._fd = -1
            raise
        self._steering_all: np.ndarray | None = None
        self._size: tuple[int, int] | None = None

    # --- opening ---------------------------------------------------------------------------
    def _open_file(self) -> int:
        p = self.path
        if not p.exists():
            raise RecordingError(f"{p}: no such file")
        if p.is_dir():
            raise RecordingError(
                f"{p}: is a folder; import it first (`pilotnet import udacity|images {p}`)"
            )
        try:
            fd = os.open(p, os.O_RDONLY)
        except OSError as e:
            raise RecordingError(f"{p}: cannot open ({e.strerror})") from None
        self._file_size = os.fstat(fd).st_size
        head = os.pread(fd, 16, 0)
        if self._file_size == 0:
            os.close(fd)
            raise RecordingError(f"{p}: empty file (0 bytes), not a drive log")
        if not head.startswith(MCAP_MAGIC):
            os.close(fd)
            raise RecordingError(f"{p}: not an MCAP file ({_what_is(head)})")
        return fd

    def _index(self) -> None:
        """Build the per-topic message index from the summary, or by one scan when it is missing."""
        self._chunks: list[_ChunkInfo] = []
        self.metadata: dict[str, dict[str, str]] = {}
        summary: Summary | None = None
        self.profile = ""
        self.library = ""
        with open(self.path, "rb") as f:
            reader = SeekingReader(f)
            try:
                header = reader.get_header()
                self.profile, self.library = header.profile, header.library
            except Exception:  # a damaged header still leaves records to scan
                pass
            try:
                summary = reader.get_summary()
            except Exception:
                summary = None
                self.truncated = True
            if summary is not None and summary.channels and summary.chunk_indexes:
                try:
                    for m in reader.iter_metadata():
                        self._add_metadata(m)
                except Exception:
                    self.metadata = {}
                    summary = None
        if summary is not None and summary.channels and summary.chunk_indexes:
            self.indexed = True
            self._schemas = dict(summary.schemas)
            self._channels = dict(summary.channels)
            self.topics = self._index_from_summary(summary)
        else:
            self.indexed = False
            self.topics = self._scan()

    def _add_metadata(self, m: Metadata) -> None:
        self.metadata.setdefault(m.name, {}).update(m.metadata)

    def _index_from_summary(self, summary: Summary) -> dict[str, TopicIndex]:
        builder = _IndexBuilder()
        for ci in summary.chunk_indexes:
            k = len(self._chunks)
            comp_len = len(ci.compression.encode())
            self._chunks.append(
                _ChunkInfo(
                    ci.chunk_start_offset,
                    ci.chunk_length,
                    ci.compression,
                    ci.uncompressed_size,
                    ci.chunk_start_offset + 9 + _CHUNK_FIXED + 4 + comp_len + 8,
                )
            )
            if not ci.message_index_offsets:
                # A chunk written without message indexes: read it once to list its messages.
                self._index_chunk_contents(k, builder)
                continue
            start = min(ci.message_index_offsets.values())
            block = _read_exact(self._fd, ci.message_index_length, start)
            for op, pos, _length in _walk_records(block):
                if op != Opcode.MESSAGE_INDEX:
                    continue
                cid, nbytes = struct.unpack_from("<HI", block, pos + 9)
                n = nbytes // 16
                rows = np.frombuffer(block, "<u8", count=2 * n, offset=pos + 9 + 6).reshape(n, 2)
                builder.add(cid, rows[:, 0], rows[:, 1], k)
        return builder.build(self._channels, self._schemas)

    def _index_chunk_contents(self, k: int, builder: _IndexBuilder) -> None:
        try:
            buf = self._chunk_bytes(k)
        except Exception as e:
            self._warn(
                f"chunk {k} at byte {self._chunks[k].start} is damaged ({e}); its messages are skipped"
            )
            return
        rows: dict[int, list[tuple[int, int]]] = {}
        for op, pos, length in _walk_records(buf):
            if op == Opcode.MESSAGE:
                cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(buf, pos + 9)
                rows.setdefault(cid, []).append((log_time, pos))
            elif op == Opcode.SCHEMA:
                s = Schema.read(ReadDataStream(BytesIO(buf[pos + 9 : pos + 9 + length])))
                self._schemas.setdefault(s.id, s)
            elif op == Opcode.CHANNEL:
                c = Channel.read(ReadDataStream(BytesIO(buf[pos + 9 : pos + 9 + length])))
                self._channels.setdefault(c.id, c)
        for cid, r in rows.items():
            a = np.array(r, np.int64)
            builder.add(cid, a[:, 0], a[:, 1], k)

    def _scan(self) -> dict[str, TopicIndex]:
        """One pass over the records of a file without usable summary (unindexed or truncated)."""
        self._schemas, self._channels = {}, {}
        builder = _IndexBuilder()
        top_rows: dict[int, list[tuple[int, int]]] = {}
        pos, end = MAGIC_SIZE, self._file_size
        complete = False
        damaged_chunks = 0
        while pos + 9 <= end:
            op, length = _RECORD_HEADER.unpack(_read_exact(self._fd, 9, pos))
            if pos + 9 + length > end:
                break  # a record cut off by the end of the file
            if op == Opcode.CHUNK:
                body = _read_exact(self._fd, length, pos + 9)
                try:
                    chunk = _parse_chunk_record(body)
                except Exception:
                    break
                comp_len = len(chunk.compression.encode())
                k = len(self._chunks)
                self._chunks.append(
                    _ChunkInfo(
                        pos,
                        9 + length,
                        chunk.compression,
                        chunk.uncompressed_size,
                        pos + 9 + _CHUNK_FIXED + 4 + comp_len + 8,
                    )
                )
                before = len(self.warnings)
                self._index_chunk_contents(k, builder)
                damaged_chunks += len(self.warnings) > before
            elif op == Opcode.MESSAGE:
                cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack(
                    _read_exact(self._fd, 22, pos + 9)
                )
                top_rows.setdefault(cid, []).append((log_time, pos))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                stream = ReadDataStream(BytesIO(_read_exact(self._fd, length, pos + 9)))
                if op == Opcode.SCHEMA:
                    s = Schema.read(stream)
                    self._schemas.setdefault(s.id, s)
                elif op == Opcode.CHANNEL:
                    c = Channel.read(stream)
                    self._channels.setdefault(c.id, c)
                else:
                    self._add_metadata(Metadata.read(stream))
            elif op in (Opcode.DATA_END, Opcode.FOOTER):
                complete = True
                break
            elif op == 0 or op > 0x0F:
                break  # not an MCAP record: damage
            pos += 9 + length
        for cid, r in top_rows.items():
            a = np.array(r, np.int64)
            builder.add(cid, a[:, 0], a[:, 1], -1)
        topics = builder.build(self._channels, self._schemas)
        if not complete:
            self.truncated = True
        return topics

    # --- choosing topics -------------------------------------------------------------------
    def _kind(self, topic: str) -> str | None:
        return CAMERA_KINDS.get(normalize_schema_name(self.topics[topic].schema_name))

    def _pick_camera(self, camera_topic: str | None) -> None:
        cams = [t for t in self.topics if self._kind(t) is not None]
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
        self._camera_kind = self._kind(chosen)
        if len(self._camera) == 0:
            raise RecordingError(f"{self.path}: camera topic {chosen} has no messages")
        if self.truncated:
            self._warn(
                f"truncated log (no summary or footer): recovered {len(self._camera)} frames of {chosen} "
                f"from {len(self._chunks)} complete chunks"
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
        candidates = [t for t in self.topics if self._steering_kind(t) is not None]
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
                key=lambda t: (order.index(self._steering_kind(t)), -len(self.topics[t]), t),
            )
        else:
            chosen = None
        self.steering_topic = chosen
        self._steering_idx = self.topics[chosen] if chosen else None
        self.steering_source: SteeringSource | None = None
        if chosen is None:
            return
        kind = self._steering_kind(chosen) or (
            "json" if self.topics[chosen].message_encoding == "json" else "float"
        )
        self._steering_kind_chosen = kind
        self.vehicle = self._vehicle(vehicle, wheelbase_m, steering_ratio)
        schema = self.topics[chosen].schema_name or "no schema"
        assumptions: list[str] = []
        if kind == "pilotnet":
            unit = "1/m"
        elif kind in ("ackermann_stamped", "ackermann"):
            unit = "road_wheel_rad"
        elif kind == "dbw":
            unit = "steering_wheel_rad"
        elif kind == "float":
            unit = steering_unit or _guess_float_unit(chosen)
            if steering_unit is None:
                assumptions.append(
                    f"{chosen} holds a bare number: assumed {_UNIT_QUANTITY[unit]} from its name"
                )
        else:
            unit = steering_unit or "json"
        if steering_unit is not None and kind not in ("float", "json"):
            assumptions.append(f"steering unit {steering_unit!r} ignored: {schema} defines its own")
        self._steering_unit = unit
        quantity = _UNIT_QUANTITY.get(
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

    # --- reading messages ------------------------------------------------------------------
    def _chunk_bytes(self, k: int) -> bytes:
        with self._lock:
            buf = self._cache.get(k)
            if buf is not None:
                self._cache.move_to_end(k)
                return buf
        info = self._chunks[k]
        raw = _read_exact(self._fd, info.length, info.start)
        if len(raw) < info.length:
            raise McapError(f"chunk at byte {info.start} is cut off")
        chunk = _parse_chunk_record(raw[9:])
        buf = _decompress(chunk, chunk.data, chunk.uncompressed_size)
        with self._lock:
            self._cache[k] = buf
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return buf

    def _raw_message(self, idx: TopicIndex, j: int) -> tuple[int, int, bytes]:
        """(channel id, log time, payload) of message j of a topic."""
        k, off = int(idx.chunk[j]), int(idx.offset[j])
        if k < 0 or self._chunks[k].compression == "":
            # Outside a chunk, or in an uncompressed one: read just this message from the file.
            base = off if k < 0 else self._chunks[k].records_offset + off
            # One read of header and payload, sized by the topic's last message (frames of a
            # topic are alike); a second read only when this one is larger.
            hint = self._size_hint.get(idx.topic, 1024)
            head = os.pread(self._fd, 31 + hint, base)
            if len(head) < 31:
                raise McapError(f"message at byte {base} is cut off")
            op, length = _RECORD_HEADER.unpack_from(head)
            if op != Opcode.MESSAGE:
                raise McapError(f"no message record at byte {base}")
            cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(head, 9)
            size = length - 22
            self._size_hint[idx.topic] = size + 64
            if size <= len(head) - 31:
                return cid, log_time, head[31 : 31 + size]
            data = head[31:] + _read_exact(self._fd, size - (len(head) - 31), base + len(head))
            if len(data) < size:
                raise McapError(f"message at byte {base} is cut off")
            return cid, log_time, data
        buf = self._chunk_bytes(k)
        op, length = _RECORD_HEADER.unpack_from(buf, off)
        if op != Opcode.MESSAGE:
            raise McapError(f"no message record at offset {off} of chunk {k}")
        cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(buf, off + 9)
        return cid, log_time, buf[off + 31 : off + 9 + length]

    def _decoder(self, cid: int) -> Callable[[bytes], Any]:
        dec = self._decoders.get(cid)
        if dec is not None:
            return dec
        ch = self._channels[cid]
        schema = self._schemas.get(ch.schema_id) if ch.schema_id else None
        for factory in self._factories:
            dec = factory.decoder_for(ch.message_encoding, schema)
            if dec is not None:
                self._decoders[cid] = dec
                return dec
        builtin = BUILTIN_ROS2_MSGDEFS.get(normalize_schema_name(schema.name)) if schema else None
        if builtin and ch.message_encoding == "cdr" and schema.encoding != "ros2msg":
            # Same id, our definition: the factory's per-id cache stays consistent in this file.
            stand_in = Schema(
                id=schema.id, name=schema.name, encoding="ros2msg", data=builtin.encode()
            )
            for factory in self._factories:
                dec = factory.decoder_for(ch.message_encoding, stand_in)
                if dec is not None:
                    self._decoders[cid] = dec
                    self.notes.append(
                        f"{ch.topic}: {schema.encoding} schema {schema.name} read with the built-in ros2msg definition"
                    )
                    return dec
        what = f"schema {schema.name!r} ({schema.encoding})" if schema else "no schema"
        raise RecordingError(
            f"{self.path}: cannot decode {ch.topic}: message encoding {ch.message_encoding!r}, {what}"
        )

    def _message(self, idx: TopicIndex, j: int) -> tuple[int, Any]:
        cid, log_time, data = self._raw_message(idx, j)
        return log_time, self._decoder(cid)(data)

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
            for i in range(min(len(self), 20)):
                try:
                    img = self.image(i)
                except CorruptFrameError:
                    continue
                self._size = (img.shape[1], img.shape[0])
                break
            else:
                raise RecordingError(
                    f"{self.path}: none of the first frames of {self.camera_topic} decodes"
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
                    _, m = self._message(idx, 0)
                    k = list(_get(m, "K", None) or _get(m, "k", None) or [])
                    d = list(_get(m, "D", None) or _get(m, "d", None) or [])
                    return CameraCalibration(
                        int(_get(m, "width", 0)),
                        int(_get(m, "height", 0)),
                        tuple(float(x) for x in k),
                        tuple(float(x) for x in d),
                        str(_get(m, "distortion_model", "") or "plumb_bob"),
                    )
                except Exception:
                    continue
        return None

    def image(self, i: int) -> np.ndarray:
        """uint8 (H, W, 3) RGB pixels of frame i."""
        return self._image(self._camera, self._camera_kind, self._check(i), unchanged=False)

    def _check(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range: {self.path} has {n} frames")
        return i % n

    def _image(self, idx: TopicIndex, kind: str, j: int, unchanged: bool) -> np.ndarray:
        try:
            _, msg = self._message(idx, j)
            return decode_image_message(kind, msg, unchanged)
        except RecordingError:
            raise
        except UnsupportedImageError as e:
            raise RecordingError(f"{self.path}: {idx.topic}: {e}") from None
        except Exception as e:
            t = int(idx.times_ns[j])
            raise CorruptFrameError(
                f"{self.path}: frame {j} of {idx.topic} (t={t} ns) is corrupt: {str(e).splitlines()[0][:160] if str(e) else type(e).__name__}",
                j,
            ) from None

    def __getitem__(self, i: int) -> Frame:
        i = self._check(i)
        return Frame(int(self._camera.times_ns[i]), self.image(i), self.steering_at(i), i)

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(
        self, start: int = 0, stop: int | None = None, step: int = 1, skip_corrupt: bool = False
    ) -> Iterator[Frame]:
        """Frames in time order; with `skip_corrupt`, damaged frames are left out with a warning."""
        steering = self.steering if self.steering_topic else None
        skipped = 0
        for i in range(start, len(self) if stop is None else min(stop, len(self)), step):
            try:
                img = self.image(i)
            except CorruptFrameError as e:
                if not skip_corrupt:
                    raise
                skipped += 1
                self._warn(str(e).split(": ", 1)[-1])
                continue
            s = None if steering is None or math.isnan(steering[i]) else float(steering[i])
            yield Frame(int(self._camera.times_ns[i]), img, s, i)

    # --- steering --------------------------------------------------------------------------
    def _steering_value(self, msg: Any) -> float:
        kind, unit, v = self._steering_kind_chosen, self._steering_unit, self.vehicle
        if kind == "pilotnet":
            return float(_get(msg, "inverse_turning_radius"))
        if kind == "ackermann_stamped":
            return _to_inverse_radius(float(msg.drive.steering_angle), unit, v)
        if kind == "ackermann":
            return _to_inverse_radius(float(_get(msg, "steering_angle")), unit, v)
        if kind == "dbw":
            return _to_inverse_radius(float(_get(msg, "steering_wheel_angle")), unit, v)
        if kind == "float":
            return _to_inverse_radius(float(_get(msg, "data")), unit, v)
        found = _json_steering(msg)
        if found is None:
            if isinstance(msg, dict) and isinstance(msg.get("data"), (int, float)):
                found = float(msg["data"]), _guess_float_unit(self.steering_topic or "")
            else:
                return math.nan
        value, u = found
        return _to_inverse_radius(value, u if unit == "json" else unit, v)

    def _steering_sample(self, j: int) -> float:
        try:
            _, msg = self._message(self._steering_idx, j)
            return self._steering_value(msg)
        except RecordingError:
            raise
        except Exception:
            return math.nan

    def steering_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """(times int64 (M,), 1/r float64 (M,)) of every steering message, at its own rate."""
        if self._steering_idx is None:
            return np.zeros(0, np.int64), np.zeros(0)
        idx = self._steering_idx
        vals = np.array([self._steering_sample(j) for j in range(len(idx))], np.float64)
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
        vals = [self._steering_sample(x) for x in near]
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
        return self._message(self.topics[topic], j)[1]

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
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        self._cache.clear()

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


def _what_is(head: bytes) -> str:
    """A guess at what a non-MCAP file is, for the error message."""
    if head.startswith(b"#ROSBAG"):
        return "a ROS 1 bag: convert it with `mcap convert in.bag out.mcap`"
    if head.startswith(b"SQLite format 3"):
        return (
            "an SQLite file, perhaps a ROS 2 .db3 bag: convert it with `ros2 bag convert` to MCAP"
        )
    if head[4:8] == b"ftyp":
        return "a video file: import it with `pilotnet import video`"
    if sniff_image_format(head):
        return "an image file: import a folder of images with `pilotnet import images`"
    if head[:4] == b"\x89MCA":
        return "a damaged MCAP header"
    return "no MCAP magic at the start"


def open_recording(
    path: str | os.PathLike,
    camera_topic: str | None = None,
    steering_topic: str | None = None,
    **kwargs: Any,
) -> Recording:
    """Open a drive log for random access; see `Recording` for the keyword arguments."""
    return Recording(path, camera_topic, steering_topic, **kwargs)
