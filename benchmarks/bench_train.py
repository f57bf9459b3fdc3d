"""Cost of a training step per C allocator setting and conv memory layout, in one run.

Trains the shipped recipe's step (batch 64, mirror, colour jitter, activation penalty) for a few
hundred steps on random frames, each run in a fresh process (the allocator setting is
process-wide and cannot be undone), the settings in turn --repeats times, and prints a Markdown
table of the medians: milliseconds per step (wall
and CPU), the share of that CPU spent in the kernel, minor page faults per step, the peak memory
and the ratio to glibc's defaults. Runs of one memory layout must end with the same weights (the
allocator moves memory, never a number); channels-last (NHWC) differs from NCHW only by float
rounding, and the script prints the largest weight difference between the two.

    python benchmarks/bench_train.py [--steps 300] [--samples 6000] [--repeats 2]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import subprocess
import sys
import tempfile
import time

# name: (bytes kept at the heap's top or None for glibc's defaults, channels-last)
SETTINGS = {
    "glibc defaults, NCHW": (None, False),
    "keep freed memory, 64 MB at the heap's top (the explorer's), NCHW": (64 * 2**20, False),
    "keep freed memory, 256 MB at the heap's top, NCHW": (256 * 2**20, False),
    "keep freed memory, 1 GB at the heap's top, NCHW": (2**30, False),
    "**keep freed memory, 256 MB, channels-last** (`pilotnet train`)": (256 * 2**20, True),
}


def run_one(trim: int | None, channels_last: bool, steps: int, samples: int, dump: str) -> dict:
    """Train in this process (a fresh one) and report its cost and a hash of the weights."""
    import numpy as np
    import torch

    from pilotnet.allocator import keep_freed_memory
    from pilotnet.training.samples import SampleSet
    from pilotnet.training.train import TrainConfig, train

    if trim is not None:
        keep_freed_memory(trim)
    torch.set_num_threads(2)
    rng = np.random.default_rng(0)
    inputs = torch.from_numpy(rng.integers(0, 256, (samples, 3, 66, 200), dtype=np.uint8))
    labels = torch.from_numpy(rng.normal(0, 0.01, samples).astype(np.float32))
    data = SampleSet(inputs, labels, torch.ones(samples), np.zeros(samples, np.int64), ["random"])
    val = SampleSet(inputs[:64], labels[:64], torch.ones(64), np.zeros(64, np.int64), ["random"])
    cfg = TrainConfig(
        steps=steps, batch_size=64, activation_l1=0.3, mirror=True, photometric=0.2,
        eval_every=steps, checkpoint_every_s=1e9, channels_last=channels_last,
    )  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        res = train(data, val, out, cfg, progress=False, trim_threshold=None)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_SELF)
    digest = hashlib.sha256()
    weights = {k: v.numpy() for k, v in res.model.state_dict().items()}
    for v in weights.values():
        digest.update(v.tobytes())
    np.savez(dump, **weights)
    user, system = after.ru_utime - before.ru_utime, after.ru_stime - before.ru_stime
    return {
        "wall_ms": 1000 * wall / steps,
        "cpu_ms": 1000 * (user + system) / steps,
        "kernel_share": system / (user + system),
        "faults": (after.ru_minflt - before.ru_minflt) / steps,
        "peak_mb": after.ru_maxrss / 1024,
        "weights": digest.hexdigest()[:16],
    }


def _median_row(runs: list[dict]) -> dict:
    """The median of each number over a setting's runs; every run must end with one weights hash."""
    import statistics

    weights = {r["weights"] for r in runs}
    row = {k: statistics.median(r[k] for r in runs) for k in runs[0] if k != "weights"}
    return {**row, "weights": weights.pop() if len(weights) == 1 else "differ between runs"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--samples", type=int, default=6000)
    ap.add_argument("--repeats", type=int, default=2, help="runs of each setting (medians shown)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--dump", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        trim_s, layout = args.child.split(",")
        trim = None if trim_s == "none" else int(trim_s)
        print(json.dumps(run_one(trim, layout == "nhwc", args.steps, args.samples, args.dump)))
        return
    runs: dict[str, list[dict]] = {name: [] for name in SETTINGS}
    dumps = {}
    tmp = tempfile.TemporaryDirectory()
    # Round-robin over the settings, --repeats times: this machine's speed drifts by tens of
    # percent within minutes, and a setting measured only after the others would carry that.
    for _ in range(args.repeats):
        for k, (name, (trim, channels_last)) in enumerate(SETTINGS.items()):
            cmd = [
                sys.executable,
                __file__,
                "--steps",
                str(args.steps),
                "--samples",
                str(args.samples),
            ]
            dumps[name] = f"{tmp.name}/{k}.npz"
            child = f"{'none' if trim is None else trim},{'nhwc' if channels_last else 'nchw'}"
            out = subprocess.run(
                [*cmd, "--child", child, "--dump", dumps[name]],
                check=True, capture_output=True, text=True,
            )  # fmt: skip
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    rows = {name: _median_row(r) for name, r in runs.items()}
    base = rows["glibc defaults, NCHW"]
    print(
        f"{args.steps} steps of 64 on {args.samples} random frames, 2 threads, one process each, "
        f"medians of {args.repeats} round-robin runs\n"
    )
    print(
        "| allocator | ms/step wall | ms/step CPU | kernel share | page faults/step | "
        "peak RSS MB | x defaults (wall) | weights |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    for name, r in rows.items():
        print(
            f"| {name} | {r['wall_ms']:.1f} | {r['cpu_ms']:.1f} | {r['kernel_share']:.0%} | "
            f"{r['faults']:.0f} | {r['peak_mb']:.0f} | {r['wall_ms'] / base['wall_ms']:.2f} | "
            f"{r['weights']} |"
        )
    import numpy as np

    same = True
    for layout in (False, True):
        hashes = {r["weights"] for n, r in rows.items() if SETTINGS[n][1] == layout}
        same &= len(hashes) == 1
    print(f"\nweights equal in every run of one layout: {same}")
    nchw, nhwc = (next(dumps[n] for n, (_, cl) in SETTINGS.items() if cl == v) for v in (0, 1))
    with np.load(nchw) as a, np.load(nhwc) as b:
        diff = max(float(np.abs(a[k] - b[k]).max()) for k in a.files)
        scale = max(float(np.abs(a[k]).max()) for k in a.files)
    print(
        f"largest weight difference, channels-last against NCHW: {diff:.2e} (largest weight {scale:.2f})"
    )
    tmp.cleanup()
    if not same:
        sys.exit("the allocator setting changed the trained weights")


if __name__ == "__main__":
    main()
