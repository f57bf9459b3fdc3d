"""The trust checks of the shipped model on the bundled recordings, as medians over sampled frames.

`frames` frames spread over the six bundled logs (`pilotnet.training.evaluate.trust_samples`),
every measure of `trust_checks` for the chosen methods: the shift test's response score and fit
quality, deletion and insertion areas against random order (40 steps, 3 random orders), cascading
parameter randomisation, temporal stability and, unless `--shuffled-steps 0`, the
data-randomisation correlation against a model trained on shuffled labels (cached in --cache).
Prints the Markdown table that `pilotnet evaluate --trust-frames` prints:

    python benchmarks/trust_bundled.py [--frames 24] [--methods visualbackprop]
"""

from __future__ import annotations

import argparse
import glob
import time
import warnings
from pathlib import Path

import torch

from pilotnet import load_model, open_recording
from pilotnet.training import evaluate as ev

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24, help="frames over all logs (default 24)")
    ap.add_argument("--methods", default="visualbackprop", help="comma-separated methods")
    ap.add_argument("--shuffled-steps", type=int, default=300, help="0: no data randomisation")
    ap.add_argument("--cache", type=Path, default=Path("runs/cache"), help="shuffled-model cache")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    model = load_model()
    paths = sorted(glob.glob(str(RECORDINGS / "*" / "*.mcap")))
    recs = [open_recording(p) for p in paths]
    t0 = time.monotonic()
    try:
        shuffled = None
        if args.shuffled_steps:
            st = ev.ShuffledSettings(steps=args.shuffled_steps)
            shuffled, _, _ = ev.shuffled_label_model(paths, args.cache, model.roi, st)
        samples = ev.trust_samples(recs, args.frames, model)
        methods = [m for m in args.methods.split(",") if m]
        trust = ev.trust_checks(model, samples, methods, shuffled_model=shuffled)  # type: ignore[arg-type]
    finally:
        for r in recs:
            r.close()
    print(f"shipped model, {len(paths)} bundled recordings ({time.monotonic() - t0:.0f} s)\n")
    print(ev.trust_markdown(trust))


if __name__ == "__main__":
    main()
