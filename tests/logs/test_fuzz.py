"""Fuzzing the reader: damaged logs from the real writers give intact frames, a warning, or one error.

Each source log (the project's RecordingWriter uncompressed, zstd and lz4; ROS 2, ROS 1, Foxglove
protobuf and JSON, chunked and unchunked) is damaged by seeded byte-level mutations: bit flips,
truncation, overwritten length fields, chunks claiming gigabytes, duplicated and removed records,
alone and two or three together. Every damaged file is read
in a child process that measures its peak memory, with a time bound per case; for each file the
outcome must be one of: every frame equal to the source's; a warning (or a CorruptFrameError
naming the frame) saying what was lost; one clean RecordingError naming the file.
"""

from __future__ import annotations

import json
import math
import random
import resource
import signal
import struct
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

SEED = 18
CASES_PER_SOURCE = 9  # one mutation each
MIXED_PER_SOURCE = 3  # two or three mutations each
CASE_SECONDS = 10
MEMORY_LIMIT_BYTES = 1.5e9
ROOT = Path(__file__).resolve().parents[2]
MUTATIONS = (
    "bitflip",
    "truncate",
    "length",
    "field",
    "duplicate",
    "remove",
    "claim",
    "bitflip",
    "length",
)


# --- the source logs ---------------------------------------------------------------------------


def write_sources(folder: Path) -> list[Path]:
    """One small log per dialect and layout, each with several chunks where it is chunked."""
    from mcap.writer import CompressionType
    from mcap_dialects import (
        CHUNKS_WITHOUT_MESSAGE_INDEX,
        UNINDEXED,
        pattern,
        write_json,
        write_protobuf,
        write_ros1,
        write_ros2,
    )

    from pilotnet.logs.writer import RecordingWriter

    paths = []
    for compression in ("none", "zstd", "lz4"):
        p = folder / f"project_{compression}.mcap"
        with RecordingWriter(p, compression=compression, chunk_size=3000) as w:
            for i in range(16):
                w.add_frame(i * 50_000_000, pattern(i), steering=0.001 * i)
        paths.append(p)
    p = folder / "ros2.mcap"
    write_ros2(p, n=12, chunk_size=2500)
    paths.append(p)
    p = folder / "ros1.mcap"
    write_ros1(p, n=8)
    paths.append(p)
    p = folder / "protobuf.mcap"
    write_protobuf(p, n=10)
    paths.append(p)
    p = folder / "json_unchunked.mcap"
    write_json(p, n=10, **{**UNINDEXED, "enable_data_crcs": True})
    paths.append(p)
    p = folder / "json_chunk_index_only.mcap"
    write_json(p, n=10, **CHUNKS_WITHOUT_MESSAGE_INDEX)
    paths.append(p)
    p = folder / "json_zstd.mcap"
    write_json(p, n=10, chunk_size=1500, compression=CompressionType.ZSTD)
    paths.append(p)
    return paths


# --- mutations ---------------------------------------------------------------------------------


def records(data: bytes, start: int = 8) -> list[tuple[int, int]]:
    """(offset, total length) of each top-level record, as far as they hold together."""
    out, pos = [], start
    while pos + 9 <= len(data):
        _op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > len(data):
            break
        out.append((pos, 9 + length))
        pos += 9 + length
    return out


def inner_records(data: bytes, recs: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The records inside uncompressed chunks (messages, channels, schemas), as (offset, length)."""
    out = []
    for pos, n in recs:
        if data[pos] != 0x06:  # Chunk
            continue
        (clen,) = struct.unpack_from("<I", data, pos + 9 + 28)
        if clen:
            continue  # compressed: its records are not in the file's bytes
        start = pos + 9 + 32 + 8
        out += [(start + p, k) for p, k in records(data[start : pos + n], 0)]
    return out


def mutate(data: bytes, kind: str, rng: random.Random) -> bytes:
    """One seeded mutation of a file's bytes; length fields are those of top-level records and
    of the records inside uncompressed chunks."""
    b = bytearray(data)
    recs = records(data)
    if len(b) < 24:  # cut to almost nothing by an earlier mutation
        return bytes(b)
    if kind == "bitflip":
        for _ in range(rng.randint(1, 6)):
            pos = rng.randrange(8, len(b))
            b[pos] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        b = b[: rng.randrange(8, max(9, len(b)))]
    elif kind == "length" and recs:
        pos, _ = rng.choice(recs + inner_records(data, recs))
        value = rng.choice([0, 1, 2**64 - 1, 2**63, 2**31, rng.randrange(2**32)])
        b[pos + 1 : pos + 9] = struct.pack("<Q", value)
    elif kind == "field":
        pos = rng.randrange(8, len(b) - 8)
        b[pos : pos + rng.choice([4, 8])] = b"\xff" * 8 if rng.random() < 0.5 else b"\x7f" * 8
        b = b[: len(data)]
    elif kind == "claim" and any(b[pos] == 0x06 for pos, _ in recs):
        # A chunk claiming gigabytes decompressed (a 230 KB chunk once expanded to 3.2 GB).
        pos = rng.choice([pos for pos, _ in recs if b[pos] == 0x06])
        b[pos + 9 + 16 : pos + 9 + 24] = struct.pack("<Q", rng.choice([3_200_000_000, 2**40]))
    elif not recs:  # damaged beyond its first record already
        b[rng.randrange(8, len(b))] ^= 0xFF
    elif kind == "duplicate":
        pos, n = rng.choice(recs)
        b[pos + n : pos + n] = b[pos : pos + n]
    elif kind == "remove":
        pos, n = rng.choice(recs[1:] or recs)
        del b[pos : pos + n]
    return bytes(b)


# --- judging one file (in the child process) ---------------------------------------------------


def read_all(path: Path) -> dict:
    """What a reader makes of a file: frames by log time, corrupt frames, warnings, or the error."""
    from pilotnet.errors import RecordingError
    from pilotnet.logs.reader import CorruptFrameError, RecordingWarning, open_recording

    out: dict = {"frames": {}, "corrupt": [], "warnings": [], "error": None}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RecordingWarning)
        try:
            with open_recording(path) as rec:
                out["warnings"] = rec.warnings
                out["count"] = len(rec)
                for i in range(len(rec)):
                    try:
                        f = rec[i]
                    except CorruptFrameError as e:
                        assert e.index == i and f"frame {i}" in str(e), str(e)
                        out["corrupt"].append(i)
                        continue
                    out["frames"][f.timestamp_ns] = (f.image, f.steering)
                rec.info()
        except RecordingError as e:
            out["error"] = str(e)
    return out


def same_steering(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def judge(path: Path, ref: dict) -> str:
    """'intact', 'warned', 'error', or 'FAIL: why'."""
    try:
        got = read_all(path)
    except Exception as e:  # anything but a RecordingError is a failure
        return f"FAIL: {type(e).__name__}: {str(e)[:200]}"
    if got["error"] is not None:
        one_line = "\n" not in got["error"] and path.name in got["error"]
        return (
            "error"
            if one_line
            else f"FAIL: error is not one line naming the file: {got['error']!r}"
        )
    changed = [
        t
        for t, (img, st) in got["frames"].items()
        if t not in ref["frames"]
        or not np.array_equal(img, ref["frames"][t][0])
        or not same_steering(st, ref["frames"][t][1])
    ]
    lost = set(ref["frames"]) - set(got["frames"])
    if not changed and not lost and got["count"] == len(ref["frames"]):
        return "intact"
    if changed and not got["warnings"]:
        return f"FAIL: frames at {changed[:5]} changed without a warning"
    if got["warnings"] or got["corrupt"]:
        return "warned"
    return f"FAIL: {len(lost)} frames lost and {got['count']} frames listed, without a warning"


def peak_rss_bytes() -> int:
    """This process's own peak resident memory.

    Linux carries ru_maxrss across exec, so a child started from a large pytest process reports
    the parent's size; VmHWM belongs to the child's own address space.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def worker(plan_file: Path) -> None:
    """Child process: judge every case of the plan, one JSON line each, with peak memory."""
    plan = json.loads(plan_file.read_text())
    refs = {src: read_all(Path(src)) for src in plan["sources"]}

    def timeout(_sig, _frame):
        raise TimeoutError(f"over {CASE_SECONDS} s")

    signal.signal(signal.SIGALRM, timeout)
    for case in plan["cases"]:
        t0 = time.perf_counter()
        signal.alarm(CASE_SECONDS)
        try:
            outcome = judge(Path(case["path"]), refs[case["source"]])
        except TimeoutError as e:
            outcome = f"FAIL: hang ({e})"
        signal.alarm(0)
        rss = peak_rss_bytes()
        print(json.dumps({**case, "outcome": outcome, "rss": rss, "s": time.perf_counter() - t0}))
        sys.stdout.flush()


# --- the test ----------------------------------------------------------------------------------


def test_damaged_logs_give_intact_frames_a_warning_or_one_clean_error(tmp_path):
    """At least 50 seeded damaged logs, each read in a bounded child: no other exception, no hang,
    no silent change or loss, never more than 1.5 GB of memory; the outcome counts are printed."""
    sources = write_sources(tmp_path)
    rng = random.Random(SEED)
    cases = []
    for src in sources:
        data = src.read_bytes()
        for k in range(CASES_PER_SOURCE + MIXED_PER_SOURCE):
            kinds = (
                [MUTATIONS[k % len(MUTATIONS)]]
                if k < CASES_PER_SOURCE
                else [rng.choice(MUTATIONS) for _ in range(rng.randint(2, 3))]
            )
            bad = tmp_path / f"{src.stem}_{k}_{'+'.join(kinds)}.mcap"
            damaged = data
            for kind in kinds:
                damaged = mutate(damaged, kind, rng)
            bad.write_bytes(damaged)
            cases.append({"source": str(src), "path": str(bad), "kind": "+".join(kinds)})
    assert len(cases) >= 50
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"sources": [str(s) for s in sources], "cases": cases}))
    env = {"PYTHONPATH": f"{ROOT}:{ROOT / 'tests'}", "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        [sys.executable, __file__, str(plan)],
        capture_output=True,
        text=True,
        env=env,
        timeout=CASE_SECONDS * len(cases),
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    assert len(results) == len(cases), proc.stderr[-3000:]
    counts: dict[str, int] = {}
    for r in results:
        key = r["outcome"] if r["outcome"].startswith("FAIL") else r["outcome"]
        counts[key.split(":")[0]] = counts.get(key.split(":")[0], 0) + 1
    print("fuzz outcomes:", counts)
    failures = [
        f"{Path(r['path']).name}: {r['outcome']}"
        for r in results
        if r["outcome"].startswith("FAIL")
    ]
    assert not failures, "\n".join(failures)
    peak = max(r["rss"] for r in results)
    slowest = max(r["s"] for r in results)
    print(f"fuzz: {len(results)} cases, peak RSS {peak / 1e6:.0f} MB, slowest case {slowest:.2f} s")
    assert peak < MEMORY_LIMIT_BYTES, f"peak RSS {peak / 1e9:.2f} GB"
    assert counts.get("intact", 0) + counts.get("warned", 0) + counts.get("error", 0) == len(cases)


if __name__ == "__main__":
    # Address space well above the RSS limit: a runaway allocation fails here, not on the machine.
    resource.setrlimit(resource.RLIMIT_AS, (8 << 30, 8 << 30))
    worker(Path(sys.argv[1]))
