"""Evaluation: autonomy formula, open-loop errors on a real MCAP, saliency mass shares, slope pooling."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from pilotnet.model.roi import Roi
from pilotnet.training.evaluate import (
    autonomy,
    mass_and_area,
    open_loop,
    open_loop_errors,
    results_markdown,
    saliency_vs_labels,
    score_from_totals,
    summarize_slopes,
    to_json,
)


def test_autonomy_is_the_papers_formula():
    """10 interventions in 600 s: (1 - 60/600) * 100 = 90%; none: 100%."""
    assert autonomy(10, 600.0) == pytest.approx(90.0)
    assert autonomy(0, 1.0) == 100.0
    assert autonomy(1, 300.0) == pytest.approx(98.0)
    with pytest.raises(ValueError):
        autonomy(0, 0.0)


def test_open_loop_errors_skip_frames_without_steering():
    """NaN labels are left out; MAE and RMSE by hand."""
    mae, rmse, n = open_loop_errors(np.array([0.1, 0.2, 0.3]), np.array([0.0, np.nan, 0.2]))
    assert n == 2 and mae == pytest.approx(0.1) and rmse == pytest.approx(0.1)
    assert math.isnan(open_loop_errors(np.zeros(2), np.full(2, np.nan))[0])


class MeanBrightness(torch.nn.Module):
    """A stand-in model whose output is the mean Y plane / 1000: predictable by hand."""

    def __init__(self):
        super().__init__()
        self.p = torch.nn.Parameter(torch.zeros(1))

    def forward(self, x):
        return x[:, 0].mean((1, 2)).unsqueeze(1) / 1000.0 + self.p


def test_open_loop_on_a_real_recording(tmp_path):
    """A log whose steering is written as the frame's brightness / 1000: the stand-in model has MAE ~0."""
    from pilotnet.logs.reader import open_recording
    from pilotnet.logs.writer import RecordingWriter

    path = tmp_path / "d.mcap"
    roi = Roi(0, 0, 1, 1)
    levels = [40, 90, 160, 200]
    with RecordingWriter(path) as w:
        for i, v in enumerate(levels):
            img = np.full((66, 200, 3), v, np.uint8)
            w.add_frame(i * 100_000_000, img, steering=v / 1000.0 + (0.01 if i == 3 else 0.0))
    with open_recording(path) as rec:
        res = open_loop(MeanBrightness(), [rec], roi=roi)
    assert res.frames == 4
    # Grey RGB v has Y = v (BT.601 weights sum to 1); JPEG keeps a flat image exact to +-1.
    assert res.mae == pytest.approx(0.01 / 4, abs=5e-4)
    assert res.rmse == pytest.approx(math.sqrt(0.01**2 / 4), abs=5e-4)
    assert list(res.per_recording.values())[0]["frames"] == 4


def test_mass_and_area_by_hand():
    """A 4x4 ROI in a 6x6 frame: mass and area per class count only pixels inside the ROI."""
    labels = np.zeros((6, 6), np.uint8)
    labels[1:3, 1:5] = 1  # 8 ROI pixels of class 1 (rows 1-2 are in the ROI)
    labels[0, :] = 2  # outside the ROI: ignored
    mask = np.zeros((6, 6))
    mask[1, 1] = 3.0  # class 1
    mask[4, 4] = 1.0  # class 0
    mask[0, 0] = 100.0  # outside
    mass, area = mass_and_area(mask, labels, (1, 1, 5, 5), 3)
    assert mass.tolist() == [1.0, 3.0, 0.0] and area.tolist() == [8.0, 8.0, 0.0]
    s = score_from_totals("m", mass, area, ["a", "b", "c"], 1)
    assert s.ratio["b"] == pytest.approx((3 / 4) / (8 / 16))
    assert s.ratio["a"] == pytest.approx((1 / 4) / (8 / 16))
    assert math.isnan(s.ratio["c"])


def test_saliency_scores_match_a_brute_force_pixel_count():
    """Pooled ratios equal a per-pixel loop over the frame-sized masks inside a non-trivial ROI."""
    pytest.importorskip("pilotnet.explain.saliency")
    from pilotnet.explain.saliency import compute_saliency
    from pilotnet.model.network import PilotNet
    from pilotnet.model.preprocess import mask_to_frame, to_network_input

    torch.manual_seed(0)
    model = PilotNet().eval()
    roi = Roi(0.1, 0.3, 0.8, 0.6)
    rng = np.random.default_rng(0)
    frames, labels = [], []
    for _ in range(3):
        f = rng.integers(0, 60, (90, 240, 3)).astype(np.uint8)
        lab = np.zeros((90, 240), np.uint8)
        c = int(rng.integers(40, 180))
        f[:, c : c + 10] = 250
        lab[:, c : c + 10] = 1
        lab[:35] = 2  # "sky" at the top, partly above the ROI (which starts at row 27)
        frames.append(f)
        labels.append(lab)
    names = ["background", "stripe", "sky"]
    scores = saliency_vs_labels(
        model, frames, labels, names, roi=roi, methods=["visualbackprop", "gradient"], batch=2
    )
    x0, y0, x1, y1 = roi.pixels(240, 90)
    for method, score in scores.items():
        mass, area = np.zeros(3), np.zeros(3)
        for f, lab in zip(frames, labels, strict=True):
            mf = mask_to_frame(
                compute_saliency(model, to_network_input(f, roi), method).mask[0, 0].numpy(),
                roi,
                240,
                90,
            )
            for yy in range(y0, y1):
                for xx in range(x0, x1):
                    mass[lab[yy, xx]] += mf[yy, xx]
                    area[lab[yy, xx]] += 1
        for k, n in enumerate(names):
            want = (mass[k] / mass.sum()) / (area[k] / area.sum())
            assert score.ratio[n] == pytest.approx(want, rel=1e-5), (method, n)
        assert score.frames == 3


def test_slope_pooling():
    """Ratio of mean slopes, and medians of per-frame ratios (frames with a zero whole slope skipped)."""
    s = summarize_slopes([0.9, 2.0, 0.0], [0.1, 0.2, 0.5], [1.0, 2.0, 0.0], "vbp")
    assert s.class1_rel == pytest.approx((2.9 / 3) / 1.0)
    assert s.class2_rel == pytest.approx((0.8 / 3) / 1.0)
    assert s.class1_rel_median == pytest.approx(0.95)
    assert s.class2_rel_median == pytest.approx(0.1)
    assert s.frames == 3


def test_markdown_and_json():
    """The results tables name every section; JSON writes NaN as null."""
    res = {
        "closed_loop": {
            "km": 10.2,
            "roads": 5,
            "elapsed_s": 850.0,
            "interventions": 1,
            "autonomy": 99.29,
            "mean_abs_offset_m": 0.2,
            "max_abs_offset_m": 1.05,
        },
        "open_loop": {"mae": 0.0021, "rmse": 0.003, "frames": 100},
        "shift": [
            {
                "method": "visualbackprop",
                "class1_rel": 0.9,
                "class2_rel": 0.1,
                "class1_rel_median": 0.8,
                "class2_rel_median": float("nan"),
                "frames": 20,
            }
        ],
        "saliency": {
            "visualbackprop": {
                "ratio": {"road": 0.5, "sky": float("nan")},
                "area_share": {"road": 0.8, "sky": 0.0},
            }
        },
    }
    md = results_markdown(res)
    assert (
        "99.29%" in md
        and "10.2 km on 5 roads" in md
        and "| visualbackprop | **0.900** | **0.100**" in md
    )
    assert "| visualbackprop | 0.50 | n/a |" in md
    back = json.loads(to_json(res))
    assert back["shift"][0]["class2_rel_median"] is None


# --- trust checks and the shuffled-label model ----------------------------------------------------


def small_drive(path, frames: int = 8):
    """A short real MCAP log: a white line that drifts across grey asphalt, steering following it."""
    from pilotnet.logs.writer import RecordingWriter

    with RecordingWriter(path, roi=Roi(0.0, 0.25, 1.0, 0.75)) as w:
        for i in range(frames):
            img = np.full((80, 240, 3), 90, np.uint8)
            img[:20] = (150, 190, 230)
            x = 60 + 12 * i
            for y in range(20, 80):
                img[y, x + (y - 20) // 2 : x + (y - 20) // 2 + 4] = 255
            w.add_frame(i * 100_000_000, img, steering=0.002 * (i - frames / 2))
    return path


def test_trust_checks_give_every_measure_of_every_method_with_its_values(tmp_path):
    """Two frames, two methods: each measure's summary is the median and percentiles of its
    per-frame values; the model against itself as the 'shuffled' model correlates 1."""
    from pilotnet.logs.reader import open_recording
    from pilotnet.model.network import PilotNet
    from pilotnet.training.evaluate import (
        TRUST_MEASURES,
        TrustSettings,
        trust_checks,
        trust_markdown,
        trust_samples,
    )

    torch.manual_seed(0)
    model = PilotNet().eval()
    with open_recording(small_drive(tmp_path / "d.mcap")) as rec:
        samples = trust_samples([rec], 2, model)
        assert [s.source.rsplit("#", 1)[1] for s in samples] == ["0", "6"]  # 7 have a successor
        st = TrustSettings(steps=4, random_orders=1, dilation=lambda w: w // 10)
        trust = trust_checks(model, samples, ["visualbackprop", "gradcam"], st, model)
    assert trust["frames"] == 2
    for m in ("visualbackprop", "gradcam"):
        res = trust["methods"][m]
        assert set(res["measures"]) == {k for k, _ in TRUST_MEASURES}
        assert res["dilation_px"] == [24, 24]  # 240 // 10: the callable got the ROI width
        for s in res["measures"].values():
            v = np.asarray(s["values"], float)
            assert v.shape == (2,)
            ok = v[np.isfinite(v)]
            assert s["frames"] == ok.size
            if ok.size:
                assert s["median"] == pytest.approx(np.median(ok))
                assert s["p10"] <= s["median"] <= s["p90"]
        assert res["measures"]["data_rank"]["median"] == pytest.approx(1.0)
        assert res["measures"]["data_ssim"]["median"] == pytest.approx(1.0)
    table = trust_markdown(trust)
    assert "| deletion area / random, per frame |" in table and "visualbackprop" in table
    json.loads(to_json({"trust": trust}))  # strict JSON: NaN written as null


def test_the_shuffled_label_model_is_trained_once_and_then_read_from_its_cache(tmp_path):
    """A 2-step run: the second call loads the same file; other settings get another file; a
    damaged file is trained again. The checkpoint says its labels were shuffled."""
    from pilotnet.model.checkpoint import load_checkpoint
    from pilotnet.training.evaluate import ShuffledSettings, shuffled_label_model

    log = small_drive(tmp_path / "d.mcap")
    cache = tmp_path / "cache"
    st = ShuffledSettings(steps=2, batch_size=4)
    m1, p1, cached1 = shuffled_label_model([log], cache, None, st)
    m2, p2, cached2 = shuffled_label_model([log], cache, None, st)
    assert (cached1, cached2) == (False, True) and p1 == p2 and p1.parent.parent == cache
    x = torch.rand(1, 3, 66, 200) * 255
    torch.testing.assert_close(m1(x), m2(x))
    assert load_checkpoint(p1).provenance["train_config"]["shuffle_labels"] is True
    _, p3, cached3 = shuffled_label_model(
        [log], cache, None, ShuffledSettings(steps=3, batch_size=4)
    )
    assert p3 != p1 and not cached3
    p1.write_bytes(b"not a checkpoint")
    _, p4, cached4 = shuffled_label_model([log], cache, None, st)
    assert p4 == p1 and not cached4 and load_checkpoint(p4).provenance["cache_key"]
