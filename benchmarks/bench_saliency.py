"""Cost of each saliency method against the forward pass alone, at batch 1 and 64, in one run.

Prints a Markdown table: median milliseconds per call and the ratio to the forward pass measured
in the same run (this machine is shared and noisy; ratios travel better than milliseconds). Rows:
forward alone, then every method of the registry (`pilotnet.explain.methods.REGISTRY`, by its
label), each built once for the model and called per batch as the explorer does, then, for
reference, VisualBackProp as a straightforward ConvTranspose2d chain (the usual port).

    python benchmarks/bench_saliency.py [--repeats 30] [--batches 1 64]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch
from torch import nn

from pilotnet import PilotNet
from pilotnet.explain.methods import REGISTRY
from pilotnet.explain.visualbackprop import conv_relu_layers, normalize_per_image


def convtranspose_vbp(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """VisualBackProp with one ConvTranspose2d per level, as public ports write it (reference)."""
    pairs = conv_relu_layers(model)
    feats: list[torch.Tensor] = []
    hooks = [
        r.register_forward_hook(lambda m, i, o: feats.append(o.mean(1, keepdim=True)))
        for _, r in pairs
    ]
    try:
        with torch.no_grad():
            model(x)
            sizes = [f.shape[-2:] for f in feats] + [x.shape[-2:]]
            m = feats[-1]
            for i in range(len(feats) - 1, -1, -1):
                conv = pairs[i][0]
                target = sizes[i - 1] if i > 0 else sizes[-1]
                natural = [
                    (m.shape[-2 + d] - 1) * conv.stride[d] + conv.kernel_size[d] for d in (0, 1)
                ]
                pad = tuple(int(target[d] - natural[d]) for d in (0, 1))
                w = torch.ones(1, 1, *conv.kernel_size)
                m = nn.functional.conv_transpose2d(m, w, stride=conv.stride, output_padding=pad)
                if i > 0:
                    m = m * feats[i - 1]
            return normalize_per_image(m)
    finally:
        for h in hooks:
            h.remove()


def measure_interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median wall time in ms of each function, calling them in turn (A B C A B C ...).

    Interleaving call by call means a burst of load from another process hits every method
    alike, so the ratios stay meaningful on a shared machine even when the milliseconds do not.
    """
    for fn in fns.values():
        fn(), fn()  # warm-up: allocator, caches, lazily built matrices
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: statistics.median(ts) for name, ts in times.items()}


def methods(model: nn.Module) -> dict[str, Callable[[torch.Tensor], object]]:
    """Row label -> the call it times: forward, every registered method, the reference chain."""

    def forward(x):
        with torch.no_grad():
            return model(x)

    table: dict[str, Callable[[torch.Tensor], object]] = {"forward alone": forward}
    for spec in REGISTRY.values():
        table[spec.label] = spec.cls(model).attribute
    table["VisualBackProp, ConvTranspose2d chain"] = lambda x: convtranspose_vbp(model, x)
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    args = parser.parse_args()
    torch.manual_seed(0)
    model = PilotNet().eval()
    results: dict[str, dict[int, float]] = {}
    for b in args.batches:
        x = torch.rand(b, 3, 66, 200) * 255
        reps = args.repeats if b <= 8 else max(5, args.repeats // 3)
        fns = {name: (lambda fn=fn, x=x: fn(x)) for name, fn in methods(model).items()}
        for name, ms in measure_interleaved(fns, reps).items():
            results.setdefault(name, {})[b] = ms
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, median of interleaved calls ({args.repeats} at batch <= 8, a third as many above)\n"
    )
    header = "| method | " + " | ".join(f"batch {b} ms | x forward" for b in args.batches) + " |"
    print(header)
    print("|---|" + "---:|---:|" * len(args.batches))
    fwd = results["forward alone"]
    for name, per_batch in results.items():
        cells = " | ".join(
            f"{per_batch[b]:.2f} | {per_batch[b] / fwd[b]:.2f}" for b in args.batches
        )
        print(f"| {name} | {cells} |")
    vbp, grad = REGISTRY["visualbackprop"].label, REGISTRY["gradient"].label
    for b in args.batches:
        ratio = results[vbp][b] / results[grad][b]
        print(f"\nbatch {b}: {vbp} costs {ratio:.2f}x an input-gradient map", end="")
    print()


if __name__ == "__main__":
    main()
