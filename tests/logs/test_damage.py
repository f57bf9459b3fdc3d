"""Damaged and hostile logs: bounded memory, one-line errors, and damage said out loud.

Each test writes a real log with the real writers, damages it the way a crash, a bad disk or an
attacker would, and checks that the reader either returns the source's frames, warns naming
what was lost, raises CorruptFrameError naming the frame, or raises one RecordingError.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.opcode import Opcode
from mcap_dialects import UNINDEXED, pattern, png, write_json

from pilotnet.errors import RecordingError
from pilotnet.logs.index import McapIndex
from pilotnet.logs.limits import ReadLimits
from pilotnet.logs.reader import CorruptFrameError, RecordingWarning, open_recording
from pilotnet.logs.writer import RecordingWriter

ROOT = Path(__file__).resolve().parents[2]


def project_log(path: Path, n: int = 20, compression: str = "none", chunk_size: int = 4000, **kw):
    """A log in the project's layout: PNG frames (exact pixels) with steering."""
    with RecordingWriter(path, compression=compression, chunk_size=chunk_size, **kw) as w:
        for i in range(n):
            w.add_frame(i * 50_000_000, png(pattern(i)), steering=0.001 * i)
    return path


def records(data: bytes, start: int = 8, end: int | None = None):
    """(opcode, offset, body length) of each record from `start`."""
    pos, end = start, len(data) if end is None else end
    while pos + 9 <= end:
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > end:
            return
        yield op, pos, length
        pos += 9 + length


def summary_start(data: bytes) -> int:
    return struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]


def fix_summary_crc(data: bytearray) -> bytearray:
    """Recompute the footer's summary CRC, as an attacker who edits the summary would."""
    start = summary_start(data)
    crc = zlib.crc32(bytes(data[start : len(data) - 8 - 4]))
    data[len(data) - 12 : len(data) - 8] = struct.pack("<I", crc)
    return data


def summary_records(data: bytes, opcode: int):
    start = summary_start(data)
    return [(pos, n) for op, pos, n in records(data, start, len(data) - 8) if op == opcode]


def channel_records(data: bytes, start: int = 8, end: int | None = None):
    """(offset, id, schema id, topic) of each Channel record between start and end."""
    out = []
    for op, pos, _n in records(data, start, end):
        if op == Opcode.CHANNEL:
            cid, sid, tlen = struct.unpack_from("<HHI", data, pos + 9)
            out.append((pos, cid, sid, bytes(data[pos + 17 : pos + 17 + tlen]).decode()))
    return out


def read_frames(path: Path, **kw) -> tuple[list, list[str]]:
    """Every frame's pixels (or the CorruptFrameError), and the warnings the reader gave."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        with open_recording(path, **kw) as rec:
            out = []
            for i in range(len(rec)):
                try:
                    out.append(rec[i].image)
                except CorruptFrameError as e:
                    out.append(e)
            return out, list(rec.warnings)


def frames_by_time(path: Path) -> tuple[dict[int, np.ndarray], list[str]]:
    """The frames that read, by log time (in ms), and the warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        with open_recording(path) as rec:
            out = {}
            for i in range(len(rec)):
                try:
                    f = rec[i]
                except CorruptFrameError:
                    continue
                out[f.timestamp_ns // 1_000_000] = f.image
            return out, list(rec.warnings)


# --- memory bounded whatever the file says -------------------------------------------------------


def _zstd_bomb(size: int) -> bytes:
    import zstandard

    c = zstandard.ZstdCompressor().compressobj()
    block = bytes(1 << 20)
    out = [c.compress(block) for _ in range(size >> 20)]
    return b"".join(out) + c.flush()


def _replace_chunk_data(data: bytes, chunk, body: bytes, uncompressed_size: int) -> bytes:
    """The chunk record rebuilt around new compressed records, claiming `uncompressed_size`."""
    head = bytearray(data[chunk.start + 9 : chunk.records_offset - 8])
    head[16:24] = struct.pack("<Q", uncompressed_size)
    head[24:28] = struct.pack("<I", 0)  # no CRC: the size claim alone must stop it
    rec_body = bytes(head) + struct.pack("<Q", len(body)) + body
    record = struct.pack("<BQ", Opcode.CHUNK, len(rec_body)) + rec_body
    return data[: chunk.start] + record + data[chunk.start + chunk.length :]


def test_a_chunk_claiming_more_than_the_limit_is_refused_naming_its_frames(tmp_path):
    """A 300 MiB zstd bomb (a few KB on disk) in one chunk: its frames raise CorruptFrameError
    saying the chunk is over the limit and how to raise it; the other chunks' frames read. The
    reader never unpacks it (the file is read unindexed: the summary no longer matches)."""
    p = project_log(tmp_path / "z.mcap", compression="zstd", chunk_size=4000)
    log = McapIndex(p)
    chunk, in_chunk = log.chunks[1], set(np.flatnonzero(log.topics["/camera/image"].chunk == 1))
    log.close()
    bomb = tmp_path / "bomb.mcap"
    bomb.write_bytes(_replace_chunk_data(p.read_bytes(), chunk, _zstd_bomb(300 << 20), 300 << 20))
    frames, warned = frames_by_time(bomb)
    assert any("over the limit" in w and "max_chunk_bytes" in w for w in warned), warned
    assert sorted(frames) == [i * 50 for i in range(20) if i not in in_chunk]
    for ms, img in frames.items():
        np.testing.assert_array_equal(img, pattern(ms // 50))


def test_a_chunk_over_the_limit_names_the_frame_and_the_limit_can_be_raised(tmp_path):
    """With a 2 KiB chunk limit, frames of 4 KB chunks are refused naming frame and limit; with
    the default limit the same file reads whole."""
    p = project_log(tmp_path / "big.mcap", chunk_size=4000)
    small = ReadLimits(max_chunk_bytes=2048)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        rec = open_recording(p, limits=small)
        with pytest.raises(CorruptFrameError, match=r"frame 0 .*over the limit.*max_chunk_bytes"):
            rec[0]
        rec.close()
    frames, _ = read_frames(p)
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f, pattern(i))


def _jpeg_claiming(width: int, height: int) -> bytes:
    from mcap_dialects import jpeg

    data = bytearray(jpeg(pattern(0)))
    at = data.index(b"\xff\xc0")
    data[at + 5 : at + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def test_a_jpeg_whose_header_claims_20000x20000_is_refused_before_decoding(tmp_path):
    """Frames whose JPEG header says 20000x20000 (1.2 GB of RGB) raise CorruptFrameError naming the
    frame and the size, in a child process whose peak memory stays far below that; frames
    between them read."""
    p = tmp_path / "huge.mcap"
    with RecordingWriter(p) as w:
        for i in range(4):
            w.add_frame(i * 10**8, _jpeg_claiming(20000, 20000) if i % 2 else png(pattern(i)))
    code = (
        "import resource, sys, warnings\n"
        "from pilotnet.logs.reader import open_recording, CorruptFrameError\n"
        "warnings.simplefilter('ignore')\n"
        "rec = open_recording(sys.argv[1])\n"
        "print('rss', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)\n"
        "for i in range(len(rec)):\n"
        "    try:\n"
        "        rec[i]; print(i, 'ok')\n"
        "    except CorruptFrameError as e:\n"
        "        print(i, e)\n"
        "print('rss', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(p)],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[1] == "0 ok" and lines[3] == "2 ok"
    assert "frame 1 " in lines[2] and "20000x20000" in lines[2] and "limit" in lines[2]
    added = int(lines[-1].split()[1]) - int(lines[0].split()[1])
    assert added < 200e6, f"reading the frames added {added / 1e6:.0f} MB"


def test_image_limit_is_a_setting(tmp_path):
    """A 32x24 frame is refused under a 500-pixel limit, naming the frame; read by default."""
    p = project_log(tmp_path / "p.mcap", n=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        with open_recording(p, limits=ReadLimits(max_image_pixels=500)) as rec:
            with pytest.raises(CorruptFrameError, match=r"frame 1 .*32x24.*max_image_pixels"):
                rec[1]
        with open_recording(p) as rec:
            np.testing.assert_array_equal(rec[1].image, pattern(1))


# --- one-line errors, never tracebacks --------------------------------------------------------------


def test_absurd_message_index_length_in_the_chunk_index_falls_back_to_the_chunk(tmp_path):
    """A chunk index claiming a message index of 2^63 bytes (summary CRC made to match): a
    warning naming the chunk, and every frame still read from the chunk itself."""
    p = project_log(tmp_path / "p.mcap")
    data = bytearray(p.read_bytes())
    pos, _n = summary_records(data, Opcode.CHUNK_INDEX)[0]
    # Fixed fields: start time, end time, chunk start, chunk length, then the offsets map.
    (map_len,) = struct.unpack_from("<I", data, pos + 9 + 32)
    at = pos + 9 + 32 + 4 + map_len  # the message index length follows the map
    data[at : at + 8] = struct.pack("<Q", 2**63)
    p.write_bytes(fix_summary_crc(data))
    frames, warned = read_frames(p)
    assert any("chunk 0" in w and "message index is damaged" in w for w in warned), warned
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f, pattern(i))


def test_message_index_offsets_pointing_elsewhere_are_noticed(tmp_path):
    """The chunk index's offset of the camera's message index moved by 16 bytes (summary CRC made
    to match), the case that read 16 of 60 frames silently: a warning, and all 60 frames."""
    p = project_log(tmp_path / "p.mcap", n=60)
    data = bytearray(p.read_bytes())
    for pos, _n in summary_records(data, Opcode.CHUNK_INDEX):
        (map_len,) = struct.unpack_from("<I", data, pos + 9 + 32)
        for k in range(0, map_len, 10):
            cid, off = struct.unpack_from("<HQ", data, pos + 9 + 36 + k)
            struct.pack_into("<HQ", data, pos + 9 + 36 + k, cid, off + 16)
    p.write_bytes(fix_summary_crc(data))
    frames, warned = read_frames(p)
    assert len(frames) == 60 and any("message index is damaged" in w for w in warned)
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f, pattern(i))


def _unindexed_json(path: Path, n: int = 6) -> bytes:
    write_json(path, n=n, **UNINDEXED)
    return path.read_bytes()


def test_unindexed_file_with_a_non_utf8_topic_gives_one_error(tmp_path):
    """An unindexed file whose camera channel's topic is not UTF-8: one RecordingError naming the
    file (the camera cannot be found), after warnings naming the damaged record."""
    p = tmp_path / "u.mcap"
    data = bytearray(_unindexed_json(p))
    pos, _cid, _sid, topic = next(c for c in channel_records(data) if c[3] == "/cam/front")
    data[pos + 17] = 0xFF
    p.write_bytes(bytes(data))
    with pytest.warns(RecordingWarning, match="damaged channel record"):
        with pytest.raises(RecordingError, match="u.mcap") as e:
            open_recording(p)
    assert "\n" not in str(e.value)


def test_unindexed_file_with_a_damaged_schema_gives_warnings_not_a_traceback(tmp_path):
    """A schema record whose name length runs past the record: skipped with a warning; the
    channels using it are said to lack a schema, and opening gives one RecordingError."""
    p = tmp_path / "u.mcap"
    data = bytearray(_unindexed_json(p))
    op, pos, _n = next(r for r in records(data) if r[0] == Opcode.SCHEMA)
    data[pos + 9 + 2 : pos + 9 + 6] = struct.pack("<I", 0xFFFFFFF0)
    p.write_bytes(bytes(data))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(RecordingError, match="u.mcap"):
            open_recording(p)
    text = " ".join(str(w.message) for w in caught)
    assert "damaged schema record" in text and "does not hold" in text


def test_a_log_time_of_2_64_minus_1_is_skipped_with_a_warning(tmp_path):
    """One camera message logged at 2^64-1 ns: skipped, said so, the other frames intact."""
    p = tmp_path / "u.mcap"
    data = bytearray(_unindexed_json(p, n=6))
    cam = next(c[1] for c in channel_records(data) if c[3] == "/cam/front")
    msgs = [pos for op, pos, _ in records(data) if op == Opcode.MESSAGE]
    first = next(m for m in msgs if struct.unpack_from("<H", data, m + 9)[0] == cam)
    data[first + 9 + 6 : first + 9 + 14] = struct.pack("<Q", 2**64 - 1)
    p.write_bytes(bytes(data))
    frames, warned = read_frames(p)
    assert any("past 2^63" in w for w in warned), warned
    assert len(frames) == 5
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f, pattern(i + 1))


@pytest.mark.parametrize("kind", ["fifo", "folder", "device"])
def test_a_fifo_folder_or_device_given_as_a_log_is_refused_at_once(tmp_path, kind):
    """`pilotnet info` on a FIFO (nobody writing), a folder or /dev/zero: one line naming it,
    exit 1, within seconds (a FIFO used to hang)."""
    if kind == "fifo":
        target = tmp_path / "pipe.mcap"
        os.mkfifo(target)
    elif kind == "folder":
        target = tmp_path / "dir.mcap"
        target.mkdir()
    else:
        target = Path("/dev/zero")
    out = subprocess.run(
        [sys.executable, "-m", "pilotnet", "info", str(target)],
        capture_output=True,
        text=True,
        timeout=30,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert out.returncode == 1
    err = out.stderr.strip()
    assert len(err.splitlines()) == 1 and str(target) in err and "Traceback" not in err


# --- never silent loss or corruption ----------------------------------------------------------------


def test_a_bad_length_in_one_message_spoils_that_frame_only(tmp_path):
    """Uncompressed chunks without CRCs: one message's record length set absurd. That frame raises
    CorruptFrameError naming it; every other frame reads (a size hint once spoiled 53 of 60)."""
    from mcap.writer import CompressionType

    p = tmp_path / "j.mcap"
    write_json(p, n=60, chunk_size=20000, compression=CompressionType.NONE, enable_crcs=False)
    log = McapIndex(p)
    cam = log.topics["/cam/front"]
    at = log.chunks[int(cam.chunk[5])].records_offset + int(cam.offset[5])
    log.close()
    data = bytearray(p.read_bytes())
    data[at + 1 : at + 9] = struct.pack("<Q", 2**40)
    p.write_bytes(bytes(data))
    frames, warned = read_frames(p)
    assert isinstance(frames[5], CorruptFrameError) and "frame 5" in str(frames[5])
    assert any("no CRC" in w for w in warned)
    for i, f in enumerate(frames):
        if i != 5:
            np.testing.assert_array_equal(f, pattern(i))


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_bit_flips_in_chunk_data_fail_the_chunks_crc_naming_its_frames(tmp_path, compression):
    """One bit flipped in a frame's payload: every frame of that chunk raises CorruptFrameError
    saying the chunk fails its CRC, none comes back with changed pixels, the rest read."""
    p = project_log(tmp_path / "p.mcap", compression=compression)
    log = McapIndex(p)
    cam = log.topics["/camera/image"]
    chunk = log.chunks[int(cam.chunk[7])]
    in_chunk = set(np.flatnonzero(cam.chunk == cam.chunk[7]).tolist())
    log.close()
    data = bytearray(p.read_bytes())
    data[(chunk.records_offset + chunk.start + chunk.length) // 2] ^= 0x10
    p.write_bytes(bytes(data))
    frames, _ = read_frames(p)
    for i, f in enumerate(frames):
        if i in in_chunk:
            assert isinstance(f, CorruptFrameError) and f"frame {i}" in str(f)
            assert "CRC" in str(f) or "decompress" in str(f)
        else:
            np.testing.assert_array_equal(f, pattern(i))


def test_duplicate_channel_ids_are_one_clean_error(tmp_path):
    """The steering channel given the camera's id, in an unindexed file and in an indexed one
    (summary CRC made to match): one RecordingError saying the id is defined twice."""
    p = tmp_path / "u.mcap"
    data = bytearray(_unindexed_json(p))
    chans = channel_records(data)
    struct.pack_into("<H", data, chans[1][0] + 9, chans[0][1])
    p.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="channel id .* defined twice"):
        open_recording(p)
    q = project_log(tmp_path / "p.mcap")
    data = bytearray(q.read_bytes())
    start = summary_start(data)
    chans = channel_records(data, start, len(data) - 8)
    struct.pack_into("<H", data, chans[1][0] + 9, chans[0][1])
    q.write_bytes(fix_summary_crc(data))
    with pytest.raises(RecordingError, match="p.mcap: channel id .* defined twice"):
        open_recording(q)


def test_a_camera_channel_pointing_at_a_missing_schema_does_not_make_the_labels_the_camera(
    tmp_path,
):
    """The camera channel's schema id points nowhere (summary CRC made to match): the label images
    must not silently become the camera: one RecordingError naming the camera topic."""
    p = tmp_path / "p.mcap"
    with RecordingWriter(p) as w:
        for i in range(4):
            w.add_frame(i * 10**8, png(pattern(i)), labels=np.full((24, 32), i, np.uint8))
    data = bytearray(p.read_bytes())
    start = summary_start(data)
    cam = next(c for c in channel_records(data, start, len(data) - 8) if c[3] == "/camera/image")
    struct.pack_into("<H", data, cam[0] + 11, 99)
    p.write_bytes(fix_summary_crc(data))
    with pytest.warns(RecordingWarning, match="schema id 99"):
        with pytest.raises(RecordingError, match="/camera/image"):
            open_recording(p)


def test_a_damaged_summary_is_not_trusted(tmp_path):
    """A bit flipped in the summary (its CRC no longer matches): a warning, and the file is
    indexed by a scan that gives every frame."""
    p = project_log(tmp_path / "p.mcap")
    data = bytearray(p.read_bytes())
    pos, _ = summary_records(data, Opcode.CHUNK_INDEX)[0]
    data[pos + 9 + 16] ^= 0x01  # the first chunk's start offset
    p.write_bytes(bytes(data))
    frames, warned = read_frames(p)
    assert any("summary section fails its CRC" in w for w in warned)
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(f, pattern(i))


def test_duplicated_message_records_are_read_once_and_said(tmp_path):
    """An unindexed file with one message record written twice: one frame, and a warning."""
    p = tmp_path / "u.mcap"
    data = bytearray(_unindexed_json(p, n=5))
    op, pos, n = next(r for r in records(data) if r[0] == Opcode.MESSAGE)
    data[pos + 9 + n : pos + 9 + n] = data[pos : pos + 9 + n]
    p.write_bytes(bytes(data))
    frames, warned = read_frames(p)
    assert len(frames) == 5 and any("repeat another" in w for w in warned)


def test_steering_that_cannot_be_read_is_reported_not_silently_nan(tmp_path):
    """A steering message whose JSON is damaged: a warning naming it (its frames lose steering)."""
    p = tmp_path / "u.mcap"
    data = bytearray(_unindexed_json(p, n=4))
    st = next(c[1] for c in channel_records(data) if c[3] == "/steering")
    op, pos, n = next(
        r
        for r in records(data)
        if r[0] == Opcode.MESSAGE and struct.unpack_from("<H", data, r[1] + 9)[0] == st
    )
    data[pos + 9 + 22] = ord("!")  # the JSON's opening brace
    p.write_bytes(bytes(data))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        with open_recording(p) as rec:
            _ = rec.steering
            assert any("steering message 0 of /steering is unreadable" in w for w in rec.warnings)
