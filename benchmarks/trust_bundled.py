"""The trust checks of the shipped model on the bundled recordings, as medians over sampled frames.

For 4 frames of each bundled log (spread over its length): the response score of the shift test
(`pilotnet.explain.fidelity`), VisualBackProp's deletion and insertion areas against random order
(`pilotnet.explain.deletion`, 40 steps, 3 random orders), and, on each log's first frame, the
rank correlation of VisualBackProp's mask once every conv layer is randomised
(`pilotnet.explain.sanity`). Prints a Markdown table of medians with the 10th and 90th
percentiles. `pilotnet evaluate` is meant to carry these per method; until then this script is
how the README's numbers are made:

    python benchmarks/trust_bundled.py [--frames 4]
"""

from __future__ import annotations

import argparse
import glob
import warnings
from pathlib import Path

import numpy as np
import torch

from pilotnet import load_model, open_recording, shift_test, to_network_input
from pilotnet.explain.deletion import deletion_curves
from pilotnet.explain.fidelity import response_score
from pilotnet.explain.saliency import compute_saliency
from pilotnet.explain.sanity import cascading_randomisation

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=4, help="frames per recording (default 4)")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    model = load_model()
    rows: dict[str, list[float]] = {
        k: [] for k in ("share1", "share2", "del", "del_r", "ins", "ins_r", "ratio", "rand")
    }
    logs = sorted(glob.glob(str(RECORDINGS / "*" / "*.mcap")))
    for path in logs:
        with open_recording(path) as rec:
            roi = rec.roi or model.roi
            for k, i in enumerate(np.linspace(0, len(rec) - 1, args.frames).astype(int)):
                image = rec.image(int(i))
                r = shift_test(model, image, roi=roi)
                score = response_score(r.shifts, r.class1, r.class2, r.whole)
                x = to_network_input([image], roi)
                mask = compute_saliency(model, x, "visualbackprop").mask[0, 0]
                c = deletion_curves(model, x, mask)
                rows["share1"].append(score.class1_share)
                rows["share2"].append(score.class2_share)
                rows["del"].append(c.deletion_area)
                rows["del_r"].append(c.deletion_random_area)
                rows["ratio"].append(c.deletion_area / c.deletion_random_area)
                rows["ins"].append(c.insertion_area)
                rows["ins_r"].append(c.insertion_random_area)
                if k == 0:
                    rows["rand"].append(
                        cascading_randomisation(model, x, "visualbackprop").after_all_conv
                    )
    names = {
        "share1": "Class 1 share of the whole image's response",
        "share2": "Class 2 share",
        "del": "deletion area, VisualBackProp order",
        "del_r": "deletion area, random order",
        "ratio": "deletion area / random, per frame",
        "ins": "insertion area, VisualBackProp order",
        "ins_r": "insertion area, random order",
        "rand": "mask rank correlation, all convs randomised",
    }
    print(f"shipped model, {len(logs)} bundled recordings, {args.frames} frames each\n")
    print("| measure | median | p10 | p90 | frames |")
    print("|---|---:|---:|---:|---:|")
    for key, label in names.items():
        v = np.asarray(rows[key], float)
        ok = v[np.isfinite(v)]
        if ok.size:
            p10, med, p90 = np.percentile(ok, [10, 50, 90])
            print(f"| {label} | {med:.2f} | {p10:.2f} | {p90:.2f} | {ok.size} |")


if __name__ == "__main__":
    main()
