"""Cost of the trust checks for one frame: deletion and insertion curves, parameter randomisation.

Target (issue 15): deletion and insertion curves of 40 steps for one frame within 100 ms, so an
explorer panel can follow the frame. Runs on the shipped model and the bundled road photo
(960x540, default ROI), and prints a Markdown table of median milliseconds, with the ratio to the
target and to one forward pass of the same number of images measured in the same run (the
machine is shared: ratios travel better than times).

    python benchmarks/bench_trust.py [--repeats 10] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import torch

from pilotnet.explain.deletion import DEFAULT_STEPS, deletion_curves
from pilotnet.explain.saliency import compute_saliency
from pilotnet.explain.sanity import cascading_randomisation
from pilotnet.model.checkpoint import load_model
from pilotnet.model.preprocess import to_network_input

DEMO = Path(__file__).resolve().parents[1] / "static" / "demo_road.jpg"
TARGET_MS = 100.0


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up: allocator, OpenCV and torch kernels
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the explorer uses 1)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    model = load_model()
    frame = cv2.cvtColor(cv2.imread(str(DEMO)), cv2.COLOR_BGR2RGB)
    x = to_network_input([frame], model.roi)  # (1, 3, 66, 200)
    mask = compute_saliency(model, x, "visualbackprop").mask[0, 0]
    n_images = 2 * DEFAULT_STEPS  # both curves; their shared ends are computed once

    def forward() -> None:
        with torch.no_grad():
            model(x.expand(n_images, -1, -1, -1).contiguous())

    fwd = median_ms(forward, args.repeats)
    rows = [
        (
            "deletion + insertion, 40 steps",
            lambda: deletion_curves(model, x, mask, random_orders=0),
        ),
        ("the same + 3 random orders", lambda: deletion_curves(model, x, mask, random_orders=3)),
    ]
    print(f"torch threads: {args.threads}; forward pass of {n_images} images: {fwd:.1f} ms\n")
    print("| measure | ms | x target (100 ms) | x forward of 80 images |")
    print("|---|---:|---:|---:|")
    for name, fn in rows:
        ms = median_ms(fn, args.repeats)
        print(f"| {name} | {ms:.1f} | {ms / TARGET_MS:.2f} | {ms / fwd:.2f} |")
    for method in ("visualbackprop", "gradient"):
        ms = median_ms(
            lambda m=method: cascading_randomisation(model, x, m), max(1, args.repeats // 5)
        )
        print(f"| randomisation strip, {method} (9 layers) | {ms:.1f} | | {ms / fwd:.2f} |")
    print("\n(ratio to target < 1 meets it)")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
