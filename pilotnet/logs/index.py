"""Random access to an MCAP file's messages: where each one lies, found without decompressing.

The mcap package reads messages in order; seeking with it costs a pass over all chunk indexes and
a whole chunk per call. `McapIndex` instead lists every message of every topic as (log time,
chunk, offset) from the message-index records after each chunk (no decompression), or, for a file
without usable summary (unindexed, or cut short by a crash), by one scan over its complete
records. A message is then one `pread` for uncompressed chunks, or one chunk through a small LRU
cache. Decoding goes through decoder factories made for this file alone: they cache by schema
id, which only means something within one file.
"""

from __future__ import annotations

import json
import os
import struct
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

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
from pilotnet.logs.format import sniff_image_format

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
# A chunk record's fixed fields: start time, end time, uncompressed size, CRC; then the
# compression string and the records' length.
_CHUNK_FIXED = 8 + 8 + 8 + 4
# A chunk longer than this is taken for damage, not read into memory.
_MAX_CHUNK_BYTES = 1 << 30


def normalize_schema_name(name: str) -> str:
    """'sensor_msgs/msg/Image', 'sensor_msgs/Image', 'sensor_msgs::msg::Image' -> 'sensor_msgs/Image'."""
    n = name.replace("::", "/").replace(".", "/")
    parts = [p for p in n.split("/") if p and p != "msg"]
    return "/".join(parts)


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


class JsonDecoderFactory(DecoderFactory):
    """Decodes JSON messages to dicts (the mcap package has no JSON decoder factory)."""

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        decode = json.JSONDecoder().decode
        return lambda data: decode(bytes(data).decode("utf-8"))


def decoder_factories() -> list[DecoderFactory]:
    """Fresh factories for one file: they cache by schema id, which only means something per file."""
    from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
    from mcap_ros1.decoder import DecoderFactory as Ros1Factory
    from mcap_ros2.decoder import DecoderFactory as Ros2Factory

    return [ProtobufFactory(), Ros2Factory(), Ros1Factory(), JsonDecoderFactory()]


# --- the index ---------------------------------------------------------------------------------


@dataclass
class ChunkInfo:
    """Where one chunk lies in the file and how it is compressed."""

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
            dc, do = np.diff(c), np.diff(o)
            in_file_order = bool(np.all((dc > 0) | ((dc == 0) & (do > 0))))
            if not (in_file_order and bool(np.all(np.diff(t) >= 0))):
                # Log-time order; ties keep file order (chunk, then offset). Most files are
                # written in time order already and skip this sort.
                order = np.lexsort((o, c, t))
                t, c, o = t[order], c[order], o[order]
            ch = channels[rows[0][0]]
            schema = schemas.get(ch.schema_id)
            out[topic] = TopicIndex(
                topic, schema.name if schema else "", ch.message_encoding, t, c, o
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


def _decompress(chunk: Chunk | ChunkInfo, data: bytes, uncompressed_size: int) -> bytes:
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


class McapIndex:
    """Every message of one MCAP file, per topic in log-time order, readable one at a time.

    Raises RecordingError (naming the file) for a missing, empty or foreign file; a truncated
    file keeps the messages of its complete chunks and sets `truncated`.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        cache_chunks: int = 8,
        warn: Callable[[str], None] | None = None,
    ):
        self.path = Path(path)
        self._fd = -1
        self.notes: list[str] = []
        self.truncated = False
        self._warn = warn or (lambda text: None)
        self._lock = threading.Lock()
        self._cache: OrderedDict[int, bytes] = OrderedDict()
        self._cache_size = max(1, int(cache_chunks))
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._size_hint: dict[str, int] = {}
        self._factories = decoder_factories()
        self._fd = self._open_file()
        try:
            self._index()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
        self._cache.clear()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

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
        self.chunks: list[ChunkInfo] = []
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
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
            self.topics = self._index_from_summary(summary)
        else:
            self.indexed = False
            self.topics = self._scan()

    def _add_metadata(self, m: Metadata) -> None:
        self.metadata.setdefault(m.name, {}).update(m.metadata)

    def _index_from_summary(self, summary: Summary) -> dict[str, TopicIndex]:
        builder = _IndexBuilder()
        for ci in summary.chunk_indexes:
            k = len(self.chunks)
            comp_len = len(ci.compression.encode())
            self.chunks.append(
                ChunkInfo(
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
        return builder.build(self.channels, self.schemas)

    def _index_chunk_contents(self, k: int, builder: _IndexBuilder) -> None:
        try:
            buf = self.chunk_bytes(k)
        except Exception as e:
            self._warn(
                f"chunk {k} at byte {self.chunks[k].start} is damaged ({e}); its messages are skipped"
            )
            return
        rows: dict[int, list[tuple[int, int]]] = {}
        for op, pos, length in _walk_records(buf):
            if op == Opcode.MESSAGE:
                cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(buf, pos + 9)
                rows.setdefault(cid, []).append((log_time, pos))
            elif op == Opcode.SCHEMA:
                s = Schema.read(ReadDataStream(BytesIO(buf[pos + 9 : pos + 9 + length])))
                self.schemas.setdefault(s.id, s)
            elif op == Opcode.CHANNEL:
                c = Channel.read(ReadDataStream(BytesIO(buf[pos + 9 : pos + 9 + length])))
                self.channels.setdefault(c.id, c)
        for cid, r in rows.items():
            a = np.array(r, np.int64)
            builder.add(cid, a[:, 0], a[:, 1], k)

    def _scan(self) -> dict[str, TopicIndex]:
        """One pass over the records of a file without usable summary (unindexed or truncated)."""
        self.schemas, self.channels = {}, {}
        builder = _IndexBuilder()
        top_rows: dict[int, list[tuple[int, int]]] = {}
        pos, end = MAGIC_SIZE, self._file_size
        complete = False
        while pos + 9 <= end:
            op, length = _RECORD_HEADER.unpack(_read_exact(self._fd, 9, pos))
            if pos + 9 + length > end:
                break  # a record cut off by the end of the file
            if op == Opcode.CHUNK:
                if length > _MAX_CHUNK_BYTES:
                    break  # an implausible length: damage
                body = _read_exact(self._fd, length, pos + 9)
                try:
                    chunk = _parse_chunk_record(body)
                except Exception:
                    break
                comp_len = len(chunk.compression.encode())
                k = len(self.chunks)
                self.chunks.append(
                    ChunkInfo(
                        pos,
                        9 + length,
                        chunk.compression,
                        chunk.uncompressed_size,
                        pos + 9 + _CHUNK_FIXED + 4 + comp_len + 8,
                    )
                )
                self._index_chunk_contents(k, builder)
            elif op == Opcode.MESSAGE:
                cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack(
                    _read_exact(self._fd, 22, pos + 9)
                )
                top_rows.setdefault(cid, []).append((log_time, pos))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                stream = ReadDataStream(BytesIO(_read_exact(self._fd, length, pos + 9)))
                if op == Opcode.SCHEMA:
                    s = Schema.read(stream)
                    self.schemas.setdefault(s.id, s)
                elif op == Opcode.CHANNEL:
                    c = Channel.read(stream)
                    self.channels.setdefault(c.id, c)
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
        topics = builder.build(self.channels, self.schemas)
        if not complete:
            self.truncated = True
        return topics

    def chunk_bytes(self, k: int) -> bytes:
        with self._lock:
            buf = self._cache.get(k)
            if buf is not None:
                self._cache.move_to_end(k)
                return buf
        info = self.chunks[k]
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

    def raw_message(self, idx: TopicIndex, j: int) -> tuple[int, int, bytes]:
        """(channel id, log time, payload) of message j of a topic."""
        k, off = int(idx.chunk[j]), int(idx.offset[j])
        if k < 0 or self.chunks[k].compression == "":
            # Outside a chunk, or in an uncompressed one: read just this message from the file.
            base = off if k < 0 else self.chunks[k].records_offset + off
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
        buf = self.chunk_bytes(k)
        op, length = _RECORD_HEADER.unpack_from(buf, off)
        if op != Opcode.MESSAGE:
            raise McapError(f"no message record at offset {off} of chunk {k}")
        cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(buf, off + 9)
        return cid, log_time, buf[off + 31 : off + 9 + length]

    def decoder(self, cid: int) -> Callable[[bytes], Any]:
        dec = self._decoders.get(cid)
        if dec is not None:
            return dec
        ch = self.channels[cid]
        schema = self.schemas.get(ch.schema_id) if ch.schema_id else None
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

    def message(self, idx: TopicIndex, j: int) -> tuple[int, Any]:
        """(log time, decoded message) of message j of a topic."""
        cid, log_time, data = self.raw_message(idx, j)
        return log_time, self.decoder(cid)(data)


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
