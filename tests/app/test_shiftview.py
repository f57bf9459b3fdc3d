"""The shift-test panel's test image, compared with the library's shift test done by hand."""

from __future__ import annotations

import time

import numpy as np
import torch
from app_helpers import road_frames

import app.shiftview
from app.shiftview import CurveRequest, CurveStore, CurveWorker, class1_of, shifted_test_image
from pilotnet.explain.shift import shift_region, translate
from pilotnet.model.network import PilotNet
from pilotnet.model.preprocess import Roi, crop_resize

ROI = Roi(0.1, 0.45, 0.8, 0.5)


def frame_and_class1():
    frame = road_frames(1)[0]
    class1 = np.zeros(frame.shape[:2], bool)
    class1[300:400, 300:500] = True  # a box inside the ROI
    return frame, class1


def test_no_shift_is_exactly_the_network_input():
    frame, class1 = frame_and_class1()
    img, outline = shifted_test_image(frame, class1, ROI, 0, 0, 0)
    np.testing.assert_array_equal(img, crop_resize(frame, ROI))
    assert outline.shape == (66, 200) and outline.any()


def test_class1_shift_equals_shift_region_on_the_whole_frame():
    """Shifting a window around the ROI gives the ROI pixels of shifting the whole frame."""
    frame, class1 = frame_and_class1()
    img, outline = shifted_test_image(frame, class1, ROI, 20, 0, 0, fill="original")
    whole = shift_region(frame, class1, 20, "x", "original", True)
    np.testing.assert_array_equal(img, crop_resize(whole, ROI))
    moved = translate(class1, 20, "x")[0]
    x0, y0, x1, y1 = ROI.pixels(960, 540)
    expected = crop_resize(
        np.repeat(moved[y0:y1, x0:x1, None].astype(np.uint8) * 255, 3, 2), Roi(0, 0, 1, 1)
    )
    assert np.mean(outline == (expected[..., 0] > 127)) > 0.98, "the outline follows Class 1"


def test_whole_shift_moves_everything():
    frame, class1 = frame_and_class1()
    img, _ = shifted_test_image(frame, class1, ROI, 0, 0, -12, fill="original")
    np.testing.assert_array_equal(img, crop_resize(np.roll(frame, -12, axis=1), ROI))


def test_class1_of_dilates_by_the_given_pixels():
    mask = np.zeros((540, 960), np.float32)
    mask[300, 480] = 1.0
    c = class1_of(mask, ROI, threshold=0.5, dilation_px=10)
    assert c[300, 470] and c[300, 490] and not c[300, 469] and not c[300, 491]


def test_curve_worker_answers_the_latest_request():
    torch.manual_seed(0)
    frame = road_frames(1)[0]
    done = []
    worker = CurveWorker(PilotNet(), lambda: done.append(1))
    try:
        req = CurveRequest(("k",), None, 30)
        worker.request(req, frame, ROI, "visualbackprop")
        end = time.monotonic() + 60
        while worker.get(req) is None and time.monotonic() < end:
            time.sleep(0.05)
        res = worker.get(req)
        assert not isinstance(res, str) and res is not None
        assert res.class1.shape == res.shifts.shape == (21,) and done
    finally:
        worker.close()


def _two_workers_on_one_request(monkeypatch, shift_test):
    """Two tabs' workers, one store, the same request at once; returns (calls, results, dones)."""
    calls = []

    def counted(*args, **kwargs):
        calls.append(1)
        time.sleep(0.3)  # long enough for the second worker to find it running
        return shift_test(*args, **kwargs)

    monkeypatch.setattr(app.shiftview, "shift_test", counted)
    monkeypatch.setattr(app.shiftview, "DEBOUNCE_S", 0.05)
    torch.manual_seed(0)
    model, frame, store = PilotNet(), road_frames(1)[0], CurveStore()
    dones: list[list[int]] = [[], []]
    workers = [CurveWorker(model, lambda k=k: dones[k].append(1), store) for k in range(2)]
    try:
        req = CurveRequest(("k",), None, 30)
        for w in workers:
            w.request(req, frame, ROI, "visualbackprop")
        end = time.monotonic() + 60
        while not all(dones) and time.monotonic() < end:
            time.sleep(0.05)
        return calls, [w.get(req) for w in workers], dones, [w.computed for w in workers]
    finally:
        for w in workers:
            w.close()


def test_tabs_asking_for_the_same_curves_at_once_compute_them_once(monkeypatch):
    from pilotnet.explain.shift import shift_test

    calls, results, dones, computed = _two_workers_on_one_request(monkeypatch, shift_test)
    assert len(calls) == 1 and sorted(computed) == [0, 1]
    assert results[0] is results[1] and not isinstance(results[0], str)
    assert dones[0] and dones[1]  # both tabs were told to draw them


def test_a_failed_shift_test_releases_the_tab_waiting_for_it(monkeypatch):
    def broken(*_args, **_kwargs):
        raise RuntimeError("no inpainting today")

    calls, results, dones, _ = _two_workers_on_one_request(monkeypatch, broken)
    assert len(calls) == 1 and dones[0] and dones[1]
    assert results[0] == results[1] == "shift test failed: RuntimeError: no inpainting today"


def test_a_worker_closed_while_it_waits_for_another_tab_stops():
    store, req = CurveStore(), CurveRequest(("k",), None, 30)
    assert store.claim(req) is None  # another tab is computing it and never finishes
    worker = CurveWorker(PilotNet(), lambda: None, store)
    worker.request(req, road_frames(1)[0], ROI, "visualbackprop")
    time.sleep(app.shiftview.DEBOUNCE_S + 0.3)  # now waiting on the other tab
    worker.close()
    worker._thread.join(timeout=2)
    assert not worker._thread.is_alive()
