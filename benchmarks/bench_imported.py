"""Forward + VisualBackProp against the forward pass alone, at batch 1, for each imported model kind.

Prints a Markdown table: median milliseconds per call and the ratio measured in the same run
(issue 14's target: at most 1.3x). Rows: the project's own PilotNet (for reference), the shared
Keras model and Rally Estonia state_dict (skipped with a note when ../shared is absent), and a
TorchScript file, a torch.export archive and an ONNX file written on the fly from PilotNet. Each is
opened with `pilotnet.model.formats.open_model`, as the explorer opens it, so the imported ones are
the rebuilt chains that VisualBackProp reads through hooks. All calls are interleaved, and each
model's forward and forward + VisualBackProp run back to back, so the ratio is the median of those
pairs: a burst of load from another process on this shared machine hits both halves of a pair
alike; the ratio of the fastest calls, which load can only slow, is printed beside it. One thread
by default, as the explorer computes.

    python benchmarks/bench_imported.py [--repeats 50] [--threads 1]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pilotnet import PilotNet  # noqa: E402
from pilotnet.explain.visualbackprop import visual_backprop  # noqa: E402
from pilotnet.model.formats import ImportOptions, open_model  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
KERAS_H5 = SHARED / "keras-behavioral-cloning" / "model.h5"
RALLY = SHARED / "rally-estonia-pilotnet" / "nvidia-v2.pt"


def written_files(folder: Path, net: nn.Module) -> dict[str, Path]:
    """A TorchScript file, a torch.export archive and an ONNX file of `net` (66x200 input)."""
    x = torch.zeros(1, 3, 66, 200)
    ts, ep, ox = folder / "m.ts", folder / "m.pt2", folder / "m.onnx"
    torch.jit.script(net).save(str(ts))
    torch.export.save(torch.export.export(net, (x,)), ep)
    with warnings.catch_warnings():  # the legacy exporter's deprecation notice
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (x,), str(ox), dynamo=False)
    return {"TorchScript (PilotNet)": ts, "torch.export (PilotNet)": ep, "ONNX (PilotNet)": ox}


def models(folder: Path) -> tuple[dict[str, nn.Module], dict[str, tuple[int, ...]], list[str]]:
    """Row label -> model and its input shape, and the notes on rows left out."""
    torch.manual_seed(0)
    net = PilotNet().eval()
    found: dict[str, nn.Module] = {"PilotNet (project, reference)": net}
    shapes: dict[str, tuple[int, ...]] = {"PilotNet (project, reference)": (3, 66, 200)}
    notes = []
    shared = {
        "Keras h5 (shared model.h5)": (KERAS_H5, ImportOptions()),
        "state_dict (shared Rally Estonia)": (
            RALLY,
            ImportOptions(activation="leaky_relu", input_size=(68, 264)),
        ),
    }
    for label, (path, opts) in shared.items():
        if not path.exists():
            notes.append(f"{label}: skipped, {path} is absent (../shared/data)")
            continue
        loaded = open_model(path, opts)
        found[label], shapes[label] = loaded.model, loaded.input_shape
    for label, path in written_files(folder, net).items():
        opts = ImportOptions(input_size=(66, 200)) if path.suffix == ".ts" else ImportOptions()
        loaded = open_model(path, opts)
        found[label], shapes[label] = loaded.model, loaded.input_shape
    return found, shapes, notes


def measure_pairs(
    pairs: dict[str, tuple[Callable[[], object], Callable[[], object]]], repeats: int
) -> dict[str, tuple[float, float, float, float]]:
    """Per label: median ms of the first call and of the second, the median of their ratio, and
    the ratio of their fastest calls."""
    for a, b in pairs.values():
        a(), a(), b(), b()  # warm-up: allocator, caches, the VisualBackProp plan
    times: dict[str, list[tuple[float, float]]] = {label: [] for label in pairs}
    for _ in range(repeats):
        for label, calls in pairs.items():
            pair = []
            for fn in calls:
                t0 = time.perf_counter()
                fn()
                pair.append((time.perf_counter() - t0) * 1e3)
            times[label].append((pair[0], pair[1]))
    return {
        label: (
            statistics.median(a for a, _ in ts),
            statistics.median(b for _, b in ts),
            statistics.median(b / a for a, b in ts),
            min(b for _, b in ts) / min(a for a, _ in ts),
        )
        for label, ts in times.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        found, shapes, notes = models(Path(tmp))
    pairs = {}
    for label, model in found.items():
        x = torch.rand(1, *shapes[label], generator=torch.Generator().manual_seed(1)) * 255

        def forward(model=model, x=x):
            with torch.no_grad():
                return model(x)

        pairs[label] = (forward, lambda model=model, x=x: visual_backprop(model, x))
    ms = measure_pairs(pairs, args.repeats)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), batch 1, median of "
        f"{args.repeats} interleaved pairs\n"
    )
    print("| model | input | forward ms | + VisualBackProp ms | ratio | ratio of fastest |")
    print("|---|---|---:|---:|---:|---:|")
    worst = 0.0
    for label in found:
        f, v, ratio, fastest = ms[label]
        worst = max(worst, ratio) if "reference" not in label else worst
        size = "x".join(str(s) for s in shapes[label][1:])
        print(f"| {label} | {size} | {f:.2f} | {v:.2f} | {ratio:.2f} | {fastest:.2f} |")
    print()
    for note in notes:
        print(note)
    print(f"largest ratio (median of pairs) of an imported model: {worst:.2f} (target <= 1.3)")


if __name__ == "__main__":
    main()
