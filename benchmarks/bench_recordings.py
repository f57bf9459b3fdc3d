"""Benchmark: an hour-long drive log (72,000 frames at 20 Hz, 640x360 JPEG) opened, scrubbed, read.

Writes the log with `RecordingWriter` (one real road frame from the bundled clip as every frame's
JPEG payload, so generation is quick while decoding costs what a real frame costs; steering at
50 Hz), then measures in a fresh process: open and index, peak memory, random frame access
(p50/p95, JPEG decode included), sequential decode rate, the whole steering array, and the mcap
package's own `iter_messages` seek to a frame as the baseline. Prints a table with ratios.

    python benchmarks/bench_recordings.py [--frames 72000] [--quality 50] [--keep FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "recordings" / "udacity-lanelines-road" / "solidWhiteRight.mcap"


def rss_mb() -> float:
    """Peak resident memory of this process so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def current_rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def generate(
    path: Path, frames: int, fps: float, steering_hz: float, quality: int, compression: str
) -> dict:
    import cv2

    from pilotnet import RecordingWriter, open_recording
    from pilotnet.model.roi import Roi

    with open_recording(CLIP) as clip:
        rgb = clip[100].image  # 640x360, a real highway frame
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    assert ok
    payload = buf.tobytes()
    frame_ns = int(1e9 / fps)
    steer_ns = int(1e9 / steering_hz)
    t0 = time.perf_counter()
    with RecordingWriter(
        path, overwrite=True, roi=Roi(), source="benchmark", compression=compression
    ) as w:
        next_steer = 0
        end = frames * frame_ns
        for i in range(frames):
            t = i * frame_ns
            while next_steer <= t and next_steer < end:
                w.add_steering(next_steer, 0.01 * np.sin(next_steer / 1e9))
                next_steer += steer_ns
            w.add_frame(t, payload)
    return {
        "write_s": time.perf_counter() - t0,
        "bytes": path.stat().st_size,
        "payload": len(payload),
    }


def measure(path: Path, n_random: int, n_seq: int, n_baseline: int) -> dict:
    """Runs in a fresh process so that memory and timings are the reader's own."""
    from mcap.reader import make_reader

    from pilotnet.logs.reader import open_recording

    base_rss = current_rss_mb()
    out: dict = {"rss_after_imports_mb": base_rss}
    t = time.perf_counter()
    rec = open_recording(path)
    out["open_s"] = time.perf_counter() - t
    out["frames"] = len(rec)
    out["chunks"] = len(rec._log.chunks)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(rec), n_random)
    times = []
    for i in idx:
        t = time.perf_counter()
        f = rec[int(i)]
        times.append(time.perf_counter() - t)
        assert f.image.shape == (360, 640, 3)
    out["random_ms"] = [
        float(np.percentile(times, 50) * 1e3),
        float(np.percentile(times, 95) * 1e3),
    ]
    # Decode alone, for the share of the cost that is JPEG.
    from pilotnet.logs.images import decode_compressed

    _, msg = rec._log.message(rec.topics[rec.camera_topic], 0)
    data = bytes(msg.data)
    t = time.perf_counter()
    for _ in range(50):
        decode_compressed(data)
    out["decode_ms"] = (time.perf_counter() - t) / 50 * 1e3
    t = time.perf_counter()
    s = rec.steering  # every steering message read once, aligned to every frame
    out["steering_array_s"] = time.perf_counter() - t
    out["steering_nan"] = int(np.isnan(s).sum())
    start = len(rec) // 2
    t = time.perf_counter()
    for _f in rec.iter_frames(start, start + n_seq):
        pass
    out["sequential_fps"] = n_seq / (time.perf_counter() - t)
    out["peak_rss_mb"] = rss_mb()
    out["added_rss_mb"] = current_rss_mb() - base_rss
    # Baseline: the mcap package's reader, seeking to a frame's time for each random frame.
    cam = rec.camera_topic
    ts = rec.timestamps_ns
    rec.close()
    base = []
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for i in idx[:n_baseline]:
            t = time.perf_counter()
            _s, _c, m = next(reader.iter_messages(topics=[cam], starting_at=int(ts[int(i)])))
            img = decode_compressed(_decode_pb(_s, m.data))
            base.append(time.perf_counter() - t)
            assert img.shape == (360, 640, 3)
    out["baseline_ms"] = [
        float(np.percentile(base, 50) * 1e3),
        float(np.percentile(base, 95) * 1e3),
    ]
    return out


_PB: dict = {}


def _decode_pb(schema, data: bytes) -> bytes:
    from mcap_protobuf.decoder import DecoderFactory

    if "dec" not in _PB:
        _PB["dec"] = DecoderFactory().decoder_for("protobuf", schema)
    return _PB["dec"](data).data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=72_000)
    ap.add_argument("--fps", type=float, default=20.0)
    ap.add_argument("--steering-hz", type=float, default=50.0)
    ap.add_argument("--quality", type=int, default=50, help="JPEG quality of the payload frame")
    ap.add_argument("--compression", default="none", choices=["none", "zstd", "lz4"])
    ap.add_argument("--random", type=int, default=500, help="random frames to time")
    ap.add_argument("--sequential", type=int, default=2000, help="frames to decode in order")
    ap.add_argument(
        "--baseline", type=int, default=30, help="random frames through mcap's iter_messages"
    )
    ap.add_argument("--keep", default=None, help="write the log here and keep it")
    ap.add_argument("--measure", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(Path(args.measure), args.random, args.sequential, args.baseline)))
        return
    tmpdir = None
    if args.keep:
        path = Path(args.keep)
    else:
        tmpdir = tempfile.TemporaryDirectory(prefix="bench_recordings_")
        path = Path(tmpdir.name) / "hour.mcap"
    gen = generate(path, args.frames, args.fps, args.steering_hz, args.quality, args.compression)
    cmd = [sys.executable, __file__, "--measure", str(path), "--random", str(args.random)]
    cmd += ["--sequential", str(args.sequential), "--baseline", str(args.baseline)]
    m = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    hours = args.frames / args.fps / 3600
    print(
        f"\n{m['frames']} frames ({hours:.2f} h at {args.fps:g} Hz), 640x360 JPEG q{args.quality} "
        f"payload {gen['payload'] / 1024:.1f} KiB, steering {args.steering_hz:g} Hz, "
        f"{gen['bytes'] / 2**30:.2f} GiB in {m['chunks']} chunks ({args.compression}); "
        f"written in {gen['write_s']:.1f} s; warm page cache\n"
    )
    rows = [
        ("open and index", f"{m['open_s'] * 1e3:.0f} ms", "<= 1000 ms", m["open_s"] / 1.0),
        (
            "peak memory (process, RSS)",
            f"{m['peak_rss_mb']:.0f} MB",
            "<= 300 MB",
            m["peak_rss_mb"] / 300,
        ),
        ("  of which after imports", f"{m['rss_after_imports_mb']:.0f} MB", "", None),
        ("  added by the recording", f"{m['added_rss_mb']:.0f} MB", "", None),
        ("random frame p50", f"{m['random_ms'][0]:.2f} ms", "", None),
        ("random frame p95", f"{m['random_ms'][1]:.2f} ms", "<= 15 ms", m["random_ms"][1] / 15),
        ("  JPEG decode alone", f"{m['decode_ms']:.2f} ms", "", None),
        (
            "sequential decode",
            f"{m['sequential_fps']:.0f} frames/s",
            ">= 20 (real time)",
            20 / m["sequential_fps"],
        ),
        ("steering of every frame (array)", f"{m['steering_array_s']:.2f} s", "", None),
        (
            "mcap iter_messages seek p50/p95",
            f"{m['baseline_ms'][0]:.1f} / {m['baseline_ms'][1]:.1f} ms",
            "baseline",
            None,
        ),
        (
            "speed-up over mcap seek (p50)",
            f"{m['baseline_ms'][0] / m['random_ms'][0]:.1f}x",
            "",
            None,
        ),
    ]
    w = max(len(r[0]) for r in rows)
    print(f"| {'measure':<{w}} | value | target | ratio to target |")
    print(f"|{'-' * (w + 2)}|---|---|---|")
    for name, val, target, ratio in rows:
        r = f"{ratio:.2f}" if ratio is not None else ""
        print(f"| {name:<{w}} | {val} | {target} | {r} |")
    print("\n(ratio to target < 1 meets it)")
    if tmpdir:
        tmpdir.cleanup()


if __name__ == "__main__":
    main()
