"""Cost of one shift test (3 curves x 21 shifts, one batch) per fill and saliency method, in one run.

Runs `shift_test` on the bundled road photo (960x540, default ROI) with every method of the
registry (`pilotnet.options.METHODS`) and, for the default method, every fill and a 320x180 copy;
prints a Markdown table: median seconds per shift test and the ratio to a single forward pass of
the 63-image batch measured in the same run (the machine is shared; ratios travel better).

    python benchmarks/bench_shift.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from pilotnet.explain.shift import DEFAULT_SHIFTS, shift_test
from pilotnet.model.network import PilotNet
from pilotnet.model.preprocess import Roi, to_network_input
from pilotnet.options import DEFAULT_FILL, DEFAULT_METHOD, FILLS, METHODS

DEMO = Path(__file__).resolve().parents[1] / "static" / "demo_road.jpg"


def median_s(fn, repeats: int) -> float:
    fn()  # warm-up: allocator, OpenCV and torch kernels
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.manual_seed(0)
    model = PilotNet().eval()
    big = cv2.cvtColor(cv2.imread(str(DEMO)), cv2.COLOR_BGR2RGB)
    small = cv2.resize(big, (320, 180), interpolation=cv2.INTER_AREA)
    n = 3 * len(DEFAULT_SHIFTS)
    batch = to_network_input(np.stack([big] * n), Roi())

    def forward() -> None:
        with torch.no_grad():
            model(batch)

    fwd = median_s(forward, args.repeats)
    print(f"torch threads: {torch.get_num_threads()}; {n}-image forward pass: {fwd * 1e3:.1f} ms\n")
    print("| frame | method | fill | s per shift test | x forward of the batch |")
    print("|---|---|---|---:|---:|")
    cases = [(big, m, DEFAULT_FILL) for m in METHODS]
    cases += [(big, DEFAULT_METHOD, f) for f in FILLS if f != DEFAULT_FILL]
    cases += [(small, DEFAULT_METHOD, f) for f in FILLS]
    for frame, method, fill in cases:
        t = median_s(
            lambda f=frame, m=method, fl=fill: shift_test(model, f, method=m, fill=fl), args.repeats
        )
        size = f"{frame.shape[1]}x{frame.shape[0]}"
        print(f"| {size} | {method} | {fill} | {t:.2f} | {t / fwd:.1f} |")


if __name__ == "__main__":
    main()
