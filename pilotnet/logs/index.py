"""Random access to an MCAP file's messages: where each one lies, found without decompressing.

The mcap package reads messages in order; seeking with it costs a pass over all chunk indexes and
a whole chunk per call. `McapIndex` instead lists every message of every topic as (log time,
chunk, offset) from the message-index records after each chunk (no decompression), or, for a file
without usable summary (unindexed, or cut short by a crash), by one scan over its complete
records. A message is then read from its chunk, kept in a small LRU cache (bounded in count and
bytes); each chunk is checked against its CRC when first read, and each message against what
the index says (channel, log time), so damage is reported rather than read. What a file claims
(chunk sizes, record lengths) is checked against the file and `ReadLimits` before anything is
allocated. Decoding goes through decoder factories made for this file alone: they cache by
schema id, which only means something within one file.
"""

from __future__ import annotations

import json
import os
import stat
import struct
import threading
import zlib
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
from pilotnet.logs.limits import DEFAULT_LIMITS, MIB, ReadLimits

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
# A chunk record's fixed fields: start time, end time, uncompressed size, CRC; then the
# compression string and the records' length.
_CHUNK_FIXED = 8 + 8 + 8 + 4
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, CRC, compression length
_FOOTER_SIZE = 9 + 8 + 8 + 4  # opcode, length, summary start, summary offsets start, CRC
_MAX_TIME_NS = 2**63 - 1  # log times are uint64; past int64 they are damage, not dates


def _reason(e: BaseException) -> str:
    return str(e).splitlines()[0][:120] if str(e) else type(e).__name__


def _limit_text(cap: int) -> str:
    return f"{cap / MIB:g} MiB; raise max_chunk_bytes or --max-chunk-mb"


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
    """Collects (channel, log time, chunk, offset) rows, then sorts them per topic.

    What cannot be indexed is reported through `warn`, never dropped quietly: messages of a
    channel the file never defines, log times past 2^63 ns, repeated messages.
    """

    def __init__(self, warn: Callable[[str], None]) -> None:
        self.parts: dict[int, list[tuple[np.ndarray, np.ndarray, int]]] = {}
        self.late: dict[int, int] = {}
        self.warn = warn
        self._warned_schema: set[int] = set()

    def add(self, channel_id: int, times: Any, offsets: Any, chunk: int) -> None:
        t = np.asarray(times, np.uint64)
        o = np.asarray(offsets, np.uint64)
        bad = t > np.uint64(_MAX_TIME_NS)
        if bad.any():
            self.late[channel_id] = self.late.get(channel_id, 0) + int(bad.sum())
            t, o = t[~bad], o[~bad]
        self.parts.setdefault(channel_id, []).append((t, o, chunk))

    def counts(self) -> dict[int, int]:
        return {cid: sum(p[0].size for p in parts) for cid, parts in self.parts.items()}

    def build(
        self, channels: dict[int, Channel], schemas: dict[int, Schema]
    ) -> dict[str, TopicIndex]:
        by_topic: dict[str, list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]] = {}
        for cid, parts in self.parts.items():
            t = np.concatenate([p[0] for p in parts]).astype(np.int64)
            o = np.concatenate([p[1] for p in parts]).astype(np.int64)
            c = np.concatenate([np.full(p[0].size, p[2], np.int32) for p in parts])
            ch = channels.get(cid)
            if ch is None:
                if t.size:
                    self.warn(
                        f"{t.size} messages on channel id {cid}, which the file never defines, are skipped"
                    )
                continue
            by_topic.setdefault(ch.topic, []).append((cid, t, o, c))
        for cid, n in sorted(self.late.items()):
            name = channels[cid].topic if cid in channels else f"channel id {cid}"
            self.warn(f"{name}: {n} messages with log times past 2^63 ns (year 2262) are skipped")
        return {
            topic: self._topic(topic, rows, channels, schemas) for topic, rows in by_topic.items()
        }

    def _topic(self, topic: str, rows: list, channels: dict, schemas: dict) -> TopicIndex:
        ids = np.concatenate([np.full(r[1].size, r[0], np.int64) for r in rows])
        t = np.concatenate([r[1] for r in rows])
        o = np.concatenate([r[2] for r in rows])
        c = np.concatenate([r[3] for r in rows])
        dc, do = np.diff(c), np.diff(o)
        in_file_order = bool(np.all((dc > 0) | ((dc == 0) & (do > 0))))
        if not (in_file_order and bool(np.all(np.diff(t) >= 0))):
            # Log-time order; ties keep file order (chunk, then offset). Most files are
            # written in time order already and skip this sort.
            order = np.lexsort((o, c, t))
            t, c, o, ids = t[order], c[order], o[order], ids[order]
        t, c, o = self._drop_repeats(topic, t, c, o, ids)
        names = {self._schema_name(channels[cid], schemas, topic) for cid, *_ in rows}
        if len(names) > 1:
            self.warn(f"{topic}: its channels carry different schemas ({', '.join(sorted(names))})")
        ch = channels[rows[0][0]]
        return TopicIndex(
            topic, self._schema_name(ch, schemas, topic), ch.message_encoding, t, c, o
        )

    def _drop_repeats(self, topic, t, c, o, ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A message repeated (same channel, same log time: a duplicated record) is kept once."""
        if t.size < 2:
            return t, c, o
        by_key = np.lexsort((ids, t))
        same = (np.diff(t[by_key]) == 0) & (np.diff(ids[by_key]) == 0)
        if not same.any():
            return t, c, o
        keep = np.ones(t.size, bool)
        keep[by_key[1:][same]] = False
        self.warn(
            f"{topic}: {int(same.sum())} messages repeat another one's channel and log time "
            "(duplicated records?); each is read once"
        )
        return t[keep], c[keep], o[keep]

    def _schema_name(self, ch: Channel, schemas: dict[int, Schema], topic: str) -> str:
        schema = schemas.get(ch.schema_id)
        if schema is None and ch.schema_id != 0:
            if ch.id not in self._warned_schema:
                self._warned_schema.add(ch.id)
                self.warn(
                    f"{topic}: channel {ch.id} refers to schema id {ch.schema_id}, which the file "
                    "does not hold: its messages cannot be decoded"
                )
        return schema.name if schema else ""


def _read_exact(fd: int, size: int, offset: int) -> bytes:
    data = os.pread(fd, size, offset)
    while len(data) < size:
        more = os.pread(fd, size - len(data), offset + len(data))
        if not more:
            break
        data += more
    return data


def _decompress(compression: str, data: Any, size: int) -> Any:
    """A chunk's records, decompressed to at most `size` bytes (its header's claim, capped)."""
    if compression == "":
        out = data
    elif compression == "zstd":
        import zstandard

        reader = zstandard.ZstdDecompressor().stream_reader(bytes(data), read_across_frames=True)
        parts, got = [], 0
        while got <= size:
            part = reader.read(size + 1 - got)
            if not part:
                break
            parts.append(part)
            got += len(part)
        out = b"".join(parts)
    elif compression == "lz4":
        import lz4.frame

        out = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=size + 1)
    else:
        raise McapError(f"unsupported chunk compression {compression!r}")
    if len(out) != size:
        raise McapError(
            f"decompresses to {'more than ' if len(out) > size else ''}{len(out)} bytes, "
            f"not the {size} its header says"
        )
    return out


def _parse_chunk_record(body: bytes) -> Chunk:
    return Chunk.read(ReadDataStream(BytesIO(body)))


def _chunk_head(raw: Any, pos: int = 0) -> tuple[int, int, str, int, int]:
    """(uncompressed size, CRC, compression, records offset, records length) of a chunk record
    whose opcode is at `pos`; McapError for a header that does not hold together."""
    if len(raw) < pos + 9 + _CHUNK_HEAD.size:
        raise McapError("chunk header is cut off")
    _start, _end, usize, crc, clen = _CHUNK_HEAD.unpack_from(raw, pos + 9)
    at = pos + 9 + _CHUNK_HEAD.size
    if clen > 32 or len(raw) < at + clen + 8:
        raise McapError(f"chunk header is damaged (compression name of {clen} bytes)")
    try:
        compression = bytes(raw[at : at + clen]).decode("ascii")
    except UnicodeDecodeError:
        raise McapError("chunk header is damaged (compression name)") from None
    (rlen,) = struct.unpack_from("<Q", raw, at + clen)
    return usize, crc, compression, at + clen + 8, rlen


def _walk_records(buf: Any) -> Iterator[tuple[int, int, int]]:
    """(opcode, offset of the record, body length) for each complete record in a buffer."""
    pos, end = 0, len(buf)
    while pos + 9 <= end:
        op, length = _RECORD_HEADER.unpack_from(buf, pos)
        if pos + 9 + length > end:
            return
        yield op, pos, length
        pos += 9 + length


def _same_channel(a: Channel, b: Channel) -> bool:
    return (a.topic, a.schema_id, a.message_encoding) == (b.topic, b.schema_id, b.message_encoding)


def _same_schema(a: Schema, b: Schema) -> bool:
    return (a.name, a.encoding, bytes(a.data)) == (b.name, b.encoding, bytes(b.data))


_FILE_KINDS = (
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _not_regular(mode: int) -> str | None:
    """What a file that is not a regular file is, for the error message."""
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in _FILE_KINDS if test(mode)), "not a regular file")


class McapIndex:
    """Every message of one MCAP file, per topic in log-time order, readable one at a time.

    Raises RecordingError (naming the file) for a missing, empty, foreign or self-contradicting
    file; a truncated file keeps the messages of its complete chunks and sets `truncated`.
    Damage found while indexing is reported through `warn`; damage found while reading a
    message (a chunk failing its CRC, an index pointing at the wrong record) raises McapError
    for that message alone.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        cache_chunks: int = 8,
        warn: Callable[[str], None] | None = None,
        limits: ReadLimits | None = None,
    ):
        self.path = Path(path)
        self.limits = limits or DEFAULT_LIMITS
        self._fd = -1
        self.notes: list[str] = []
        self.truncated = False
        self._warn = warn or (lambda text: None)
        self._lock = threading.Lock()
        self._cache: OrderedDict[int, Any] = OrderedDict()
        self._cached_bytes = 0
        self._bad_chunks: dict[int, str] = {}
        self._warned_no_crc = False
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
        try:
            mode = os.stat(p).st_mode
        except FileNotFoundError:
            raise RecordingError(f"{p}: no such file") from None
        except OSError as e:
            raise RecordingError(f"{p}: cannot open ({e.strerror})") from None
        if stat.S_ISDIR(mode):
            raise RecordingError(
                f"{p}: is a folder; import it first (`pilotnet import udacity|images {p}`)"
            )
        what = _not_regular(mode)
        if what:
            raise RecordingError(f"{p}: is {what}, not a drive log file")
        try:
            # Non-blocking: should the name become a FIFO after the check, open does not wait.
            fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as e:
            raise RecordingError(f"{p}: cannot open ({e.strerror})") from None
        st = os.fstat(fd)
        problem = _not_regular(st.st_mode)
        if problem:
            os.close(fd)
            raise RecordingError(f"{p}: is {problem}, not a drive log file")
        self._file_size = st.st_size
        head = os.pread(fd, 16, 0)
        if self._file_size == 0:
            os.close(fd)
            raise RecordingError(f"{p}: empty file (0 bytes), not a drive log")
        if not head.startswith(MCAP_MAGIC):
            os.close(fd)
            raise RecordingError(f"{p}: not an MCAP file ({_what_is(head)})")
        return fd

    # --- indexing -----------------------------------------------------------------------------
    def _index(self) -> None:
        """Build the per-topic message index from the summary, or by one scan when it is missing
        or cannot be trusted."""
        self.chunks: list[ChunkInfo] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.profile = ""
        self.library = ""
        summary = self._trusted_summary()
        if summary is not None and summary.channels and summary.chunk_indexes:
            self.indexed = True
            for s in summary.schemas.values():
                self._add_schema(s)
            for c in summary.channels.values():
                self._add_channel(c)
            self.topics = self._index_from_summary(summary)
        else:
            self.indexed = False
            self.metadata = {}
            self.topics = self._scan()

    def _trusted_summary(self) -> Summary | None:
        """The file's summary through mcap's reader, after checking its CRC and that no channel
        or schema id is defined twice; None (index by a scan) when it is missing or damaged."""
        self._data_end = self._file_size
        checked = self._check_summary_bytes()
        with os.fdopen(os.dup(self._fd), "rb") as f:
            try:
                header = SeekingReader(f, record_size_limit=self._record_limit()).get_header()
                self.profile, self.library = header.profile, header.library
            except Exception:  # a damaged header still leaves the summary and the records
                self.notes.append("the header record is damaged (profile and library unknown)")
            if not checked:
                return None
            try:
                f.seek(0)
                reader = SeekingReader(f, record_size_limit=self._record_limit())
                summary = reader.get_summary()
                for m in reader.iter_metadata():
                    self._add_metadata(m)
            except Exception as e:
                self.metadata = {}
                self._warn(
                    f"summary section does not parse ({_reason(e)}): indexed by a scan instead"
                )
                return None
        return summary

    def _record_limit(self) -> int:
        """The most a summary, message index or definition record may hold (a chunk has its own)."""
        return min(self._file_size, max(self.limits.max_chunk_bytes, 64 * MIB))

    def _footer(self) -> tuple[int, int] | None:
        """(summary start, summary CRC) from the footer, or None when the file has no footer."""
        at = self._file_size - MAGIC_SIZE - _FOOTER_SIZE
        if at < MAGIC_SIZE:
            return None
        raw = _read_exact(self._fd, _FOOTER_SIZE + MAGIC_SIZE, at)
        op, length = _RECORD_HEADER.unpack_from(raw)
        if op != Opcode.FOOTER or length != _FOOTER_SIZE - 9 or raw[-MAGIC_SIZE:] != MCAP_MAGIC:
            return None
        start, _offsets, crc = struct.unpack_from("<QQI", raw, 9)
        return start, crc

    def _check_summary_bytes(self) -> bool:
        """True when the summary section exists and holds together (CRC, one definition per id).

        Raises RecordingError when a channel or schema id has two different definitions."""
        footer = self._footer()
        if footer is None or footer[0] == 0:
            return False
        start, crc = footer
        end = self._file_size - MAGIC_SIZE - 4  # the CRC covers the footer up to itself
        if not MAGIC_SIZE < start <= end - _FOOTER_SIZE + 4 or end - start > self._record_limit():
            self._warn(f"footer points at no summary (byte {start}): indexed by a scan instead")
            return False
        data = _read_exact(self._fd, end - start, start)
        if crc and zlib.crc32(data) != crc:
            self._warn("summary section fails its CRC check (damaged): indexed by a scan instead")
            return False
        self._data_end = start
        for op, pos, length in _walk_records(data):
            if op not in (Opcode.SCHEMA, Opcode.CHANNEL):
                continue
            try:
                stream = ReadDataStream(BytesIO(data[pos + 9 : pos + 9 + length]))
                record = Schema.read(stream) if op == Opcode.SCHEMA else Channel.read(stream)
            except Exception:
                self._warn("summary section holds a damaged record: indexed by a scan instead")
                return False
            if op == Opcode.SCHEMA:
                self._add_schema(record)
            else:
                self._add_channel(record)
        self.schemas, self.channels = {}, {}
        return True

    def _add_schema(self, s: Schema) -> None:
        old = self.schemas.get(s.id)
        if old is None:
            self.schemas[s.id] = s
        elif not _same_schema(old, s):
            raise RecordingError(
                f"{self.path}: schema id {s.id} is defined twice ({old.name!r} and {s.name!r}): "
                "its messages cannot be decoded with any confidence"
            )

    def _add_channel(self, c: Channel) -> None:
        old = self.channels.get(c.id)
        if old is None:
            self.channels[c.id] = c
        elif not _same_channel(old, c):
            raise RecordingError(
                f"{self.path}: channel id {c.id} is defined twice ({old.topic!r} and {c.topic!r}): "
                "its messages cannot be told apart"
            )

    def _add_metadata(self, m: Metadata) -> None:
        self.metadata.setdefault(m.name, {}).update(m.metadata)

    def _index_from_summary(self, summary: Summary) -> dict[str, TopicIndex]:
        builder = _IndexBuilder(self._warn)
        listed: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # chunk, channel, times, offsets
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
            rows = self._message_index_rows(ci)
            if isinstance(rows, str):
                self._warn(
                    f"chunk {k} at byte {ci.chunk_start_offset}: its message index is damaged "
                    f"({rows}); its messages were listed from the chunk itself"
                )
                self._index_chunk_contents(k, builder)
                continue
            listed += [(k, cid, times, offsets) for cid, times, offsets in rows]
        bad = self._implausible_entries(summary, listed)
        for k, cid, times, offsets in listed:
            if k not in bad:
                builder.add(cid, times, offsets, k)
        for k, why in sorted(bad.items()):
            self._warn(
                f"chunk {k} at byte {self.chunks[k].start}: its message index is damaged "
                f"({why}); its messages were listed from the chunk itself"
            )
            self._index_chunk_contents(k, builder)
        self._check_counts(summary, builder)
        return builder.build(self.channels, self.schemas)

    def _implausible_entries(self, summary: Summary, listed: list) -> dict[int, str]:
        """Chunks whose message index entries point past the chunk's end or log times outside
        its time range: checked for all chunks at once (a few array operations, not per chunk)."""
        if not listed:
            return {}
        k = np.concatenate([np.full(r[2].size, r[0], np.int64) for r in listed])
        t = np.concatenate([r[2] for r in listed])
        o = np.concatenate([r[3] for r in listed])
        cis = summary.chunk_indexes
        size = np.array([ci.uncompressed_size for ci in cis], np.uint64)[k]
        lo = np.array([ci.message_start_time for ci in cis], np.uint64)[k]
        hi = np.array([ci.message_end_time for ci in cis], np.uint64)[k]
        past_end = o + np.uint64(31) > size
        outside = (hi > 0) & ((t < lo) | (t > hi))
        bad: dict[int, str] = {}
        for j in np.unique(k[outside]).tolist():
            bad[j] = "log times outside the chunk's time range"
        for j in np.unique(k[past_end]).tolist():
            bad[j] = "offsets past the chunk's end"
        return bad

    def _message_index_rows(self, ci: Any) -> list[tuple[int, np.ndarray, np.ndarray]] | str:
        """(channel id, log times, offsets) from one chunk's message index records, each found
        where the chunk index says and checked; a string saying what is wrong otherwise."""
        lo, size = min(ci.message_index_offsets.values()), ci.message_index_length
        if lo < ci.chunk_start_offset or lo + size > self._data_end or size > self._record_limit():
            return f"{size} bytes at byte {lo} lie outside the data"
        block = _read_exact(self._fd, size, lo)
        rows = []
        for cid, at in ci.message_index_offsets.items():
            pos = at - lo
            if pos + 15 > len(block):
                return f"channel {cid}'s record lies outside it"
            op, length = _RECORD_HEADER.unpack_from(block, pos)
            if op != Opcode.MESSAGE_INDEX or length < 6 or pos + 9 + length > len(block):
                return f"no message index record for channel {cid} at byte {at}"
            rcid, nbytes = struct.unpack_from("<HI", block, pos + 9)
            if rcid != cid or nbytes != length - 6 or nbytes % 16:
                return f"the record at byte {at} does not hold channel {cid}'s entries"
            a = np.frombuffer(block, "<u8", count=nbytes // 8, offset=pos + 15).reshape(-1, 2)
            rows.append((cid, a[:, 0], a[:, 1]))
        return rows

    def _check_counts(self, summary: Summary, builder: _IndexBuilder) -> None:
        """The statistics' message count per channel against what the indexes list."""
        stats = summary.statistics
        if stats is None or not stats.channel_message_counts:
            return
        listed = builder.counts()
        for cid, n in sorted(stats.channel_message_counts.items()):
            got = listed.get(cid, 0)
            if got != n and cid in self.channels:
                self._warn(
                    f"{self.channels[cid].topic}: the file's statistics count {n} messages, "
                    f"its indexes locate {got}"
                )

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
                if length < 22:
                    self._warn(f"chunk {k}: message record at offset {pos} is damaged; skipped")
                    continue
                cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(buf, pos + 9)
                rows.setdefault(cid, []).append((log_time, pos))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                self._definition(op, bytes(buf[pos + 9 : pos + 9 + length]), f"chunk {k}")
        for cid, r in rows.items():
            a = np.array(r, np.uint64)
            builder.add(cid, a[:, 0], a[:, 1], k)

    def _definition(self, op: int, body: bytes, where: str) -> None:
        """Add a schema, channel or metadata record; a damaged one is skipped with a warning."""
        # Keyed by int, as `op` comes: an Opcode (an IntEnum) hashes as its value.
        names: dict[int, str] = {
            Opcode.SCHEMA: "schema",
            Opcode.CHANNEL: "channel",
            Opcode.METADATA: "metadata",
        }
        try:
            stream = ReadDataStream(BytesIO(body))
            if op == Opcode.SCHEMA:
                record: Any = Schema.read(stream)
            elif op == Opcode.CHANNEL:
                record = Channel.read(stream)
            else:
                record = Metadata.read(stream)
        except Exception as e:
            reason = str(e).splitlines()[0][:80] if str(e) else type(e).__name__
            self._warn(f"{where}: a damaged {names[op]} record is skipped ({reason})")
            return
        if op == Opcode.SCHEMA:
            self._add_schema(record)
        elif op == Opcode.CHANNEL:
            self._add_channel(record)
        else:
            self._add_metadata(record)

    def _scan(self) -> dict[str, TopicIndex]:
        """One pass over the records of a file without usable summary (unindexed or truncated)."""
        self.schemas, self.channels = {}, {}
        self._data_end = self._file_size
        builder = _IndexBuilder(self._warn)
        top_rows: dict[int, list[tuple[int, int]]] = {}
        pos, end = MAGIC_SIZE, self._file_size
        data_crc: int | None = None
        while pos + 9 <= end:
            op, length = _RECORD_HEADER.unpack(_read_exact(self._fd, 9, pos))
            if pos + 9 + length > end:
                break  # a record cut off by the end of the file
            where = f"record at byte {pos}"
            if op == Opcode.CHUNK:
                self._scan_chunk(pos, length, builder)
            elif op == Opcode.MESSAGE:
                if length < 22:
                    self._warn(f"{where}: a damaged message record is skipped")
                else:
                    cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack(
                        _read_exact(self._fd, 22, pos + 9)
                    )
                    top_rows.setdefault(cid, []).append((log_time, pos))
            elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                if length > self._record_limit():
                    self._warn(f"{where}: a record of {length} bytes is skipped (over the limit)")
                else:
                    self._definition(op, _read_exact(self._fd, length, pos + 9), where)
            elif op in (Opcode.DATA_END, Opcode.FOOTER):
                data_crc = 0
                if op == Opcode.DATA_END and length >= 4:
                    (data_crc,) = struct.unpack("<I", _read_exact(self._fd, 4, pos + 9))
                    self._check_data_crc(pos, data_crc)
                break
            elif op == 0 or 0x10 <= op < 0x80:
                self._warn(
                    f"{where} is damaged (opcode {op:#x}): the remaining {end - pos} bytes are not read"
                )
                break
            pos += 9 + length
        for cid, r in top_rows.items():
            a = np.array(r, np.uint64)
            builder.add(cid, a[:, 0], a[:, 1], -1)
        topics = builder.build(self.channels, self.schemas)
        if data_crc is None:
            self.truncated = True
        elif self._footer() is None:
            # A complete data section always has a summary and footer after it.
            self._warn(
                "the file is damaged after its data section (no valid footer): its records were "
                "found by a scan, which cannot tell whether any are missing"
            )
        elif data_crc == 0 and top_rows:
            self._warn(
                f"{sum(map(len, top_rows.values()))} messages lie outside chunks with no CRC to "
                "check them (written without data CRCs): damage to them would go unnoticed"
            )
        return topics

    def _scan_chunk(self, pos: int, length: int, builder: _IndexBuilder) -> None:
        try:
            head = _read_exact(self._fd, min(9 + length, 9 + _CHUNK_HEAD.size + 48), pos)
            _usize, _crc, compression, rel, rlen = _chunk_head(head)
            usize = _usize
        except McapError as e:
            self._warn(f"chunk at byte {pos} is damaged ({e}); its messages are skipped")
            return
        k = len(self.chunks)
        self.chunks.append(ChunkInfo(pos, 9 + length, compression, usize, pos + rel))
        self._index_chunk_contents(k, builder)

    def _check_data_crc(self, data_end: int, crc: int) -> None:
        if crc == 0:
            return
        got, at = 0, 0
        while at < data_end:
            block = _read_exact(self._fd, min(8 << 20, data_end - at), at)
            got = zlib.crc32(block, got)
            at += len(block)
        if got != crc:
            self._warn(
                "data section fails its CRC check (damaged): messages outside chunks may be "
                "altered; chunks are checked on their own"
            )

    # --- reading ------------------------------------------------------------------------------
    def chunk_bytes(self, k: int) -> Any:
        """Chunk k's records, decompressed and checked against the chunk's CRC (the verdict is
        kept: a chunk that failed fails again at once)."""
        with self._lock:
            buf = self._cache.get(k)
            if buf is not None:
                self._cache.move_to_end(k)
                return buf
            bad = self._bad_chunks.get(k)
        if bad is not None:
            raise McapError(bad)
        try:
            buf = self._load_chunk(k)
        except McapError as e:
            with self._lock:
                self._bad_chunks[k] = str(e)
            raise
        with self._lock:
            self._cache[k] = buf
            self._cached_bytes += len(buf)
            while len(self._cache) > 1 and (
                len(self._cache) > self._cache_size or self._cached_bytes > self.limits.cache_bytes
            ):
                _, old = self._cache.popitem(last=False)
                self._cached_bytes -= len(old)
        return buf

    def _load_chunk(self, k: int) -> Any:
        info, cap = self.chunks[k], self.limits.max_chunk_bytes
        where = f"chunk {k} at byte {info.start}"
        if info.start < MAGIC_SIZE or info.start + info.length > self._file_size:
            raise McapError(f"{where} lies beyond the end of the file ({info.length} bytes)")
        if info.length > cap + (cap >> 4) + 4096:
            raise McapError(
                f"{where} is {info.length} bytes long, over the limit ({_limit_text(cap)})"
            )
        raw = _read_exact(self._fd, info.length, info.start)
        op, length = _RECORD_HEADER.unpack_from(raw)
        if op != Opcode.CHUNK or 9 + length != len(raw):
            raise McapError(f"{where}: no chunk record there")
        usize, crc, compression, rel, rlen = _chunk_head(raw)
        if rel + rlen > len(raw):
            raise McapError(f"{where}: its header claims more data than the record holds")
        if usize > cap:
            raise McapError(
                f"{where} claims {usize} bytes decompressed, over the limit ({_limit_text(cap)})"
            )
        try:
            buf = _decompress(compression, memoryview(raw)[rel : rel + rlen], usize)
        except McapError as e:
            raise McapError(f"{where} {e}") from None
        except Exception as e:
            raise McapError(f"{where} does not decompress ({type(e).__name__}: {e})") from None
        if crc and zlib.crc32(buf) != crc:
            raise McapError(f"{where} fails its CRC check (damaged data)")
        if not crc and not self._warned_no_crc:
            self._warned_no_crc = True
            self._warn(f"{where} carries no CRC: damage to its frames would go unnoticed")
        return buf

    def raw_message(self, idx: TopicIndex, j: int) -> tuple[int, int, bytes]:
        """(channel id, log time, payload) of message j of a topic, checked against the index."""
        k, off = int(idx.chunk[j]), int(idx.offset[j])
        if k < 0:
            cid, log_time, data = self._loose_message(idx, off)
            where = f"byte {off}"
        else:
            buf = self.chunk_bytes(k)
            where = f"offset {off} of chunk {k}"
            if off + 31 > len(buf):
                raise McapError(f"the message index points past the end of chunk {k} ({where})")
            op, length = _RECORD_HEADER.unpack_from(buf, off)
            if op != Opcode.MESSAGE:
                raise McapError(f"the message index points at no message ({where})")
            if length < 22 or off + 9 + length > len(buf):
                raise McapError(f"the message at {where} has a bad length ({length})")
            cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(buf, off + 9)
            data = bytes(buf[off + 31 : off + 9 + length])
        ch = self.channels.get(cid)
        if ch is None or ch.topic != idx.topic or log_time != int(idx.times_ns[j]):
            raise McapError(
                f"the message at {where} (channel {cid}, log time {log_time}) is not the one "
                f"the index lists ({idx.topic} at {int(idx.times_ns[j])})"
            )
        return cid, log_time, data

    def _loose_message(self, idx: TopicIndex, base: int) -> tuple[int, int, bytes]:
        """A message outside any chunk: one read of header and payload, sized by the topic's last
        good message (frames of a topic are alike); a second read only when this one is larger."""
        hint = self._size_hint.get(idx.topic, 1024)
        head = os.pread(self._fd, 31 + hint, base)
        if len(head) < 31:
            raise McapError(f"message at byte {base} is cut off")
        op, length = _RECORD_HEADER.unpack_from(head)
        if op != Opcode.MESSAGE:
            raise McapError(f"no message record at byte {base}")
        if length < 22 or base + 9 + length > self._data_end:
            raise McapError(f"the message at byte {base} has a bad length ({length})")
        cid, _seq, log_time, _pub = _MESSAGE_HEADER.unpack_from(head, 9)
        size = length - 22
        if size <= len(head) - 31:
            data = head[31 : 31 + size]
        else:
            data = head[31:] + _read_exact(self._fd, size - (len(head) - 31), base + len(head))
            if len(data) < size:
                raise McapError(f"message at byte {base} is cut off")
        # Only a message read in full sets the hint: a bad length must not spoil the next read.
        self._size_hint[idx.topic] = min(size + 64, 1 << 20)
        return cid, log_time, data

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
        if builtin and schema and ch.message_encoding == "cdr" and schema.encoding != "ros2msg":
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
