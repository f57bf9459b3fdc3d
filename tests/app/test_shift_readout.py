"""The shift-test panel: a combined shift is named as such and not put on the single-region curves;
the sliders' range, the curves' shifts and the dilation follow the ROI's width in pixels."""

from __future__ import annotations

import cv2
import numpy as np
from app_helpers import road_frames, sensitive_model
from wire_helpers import close_and_join, wait_for

from app import monitor
from app.session import ClientSession
from app.shared import Shared
from app.shiftview import curve_request, frame_sizes, shift_range, shift_readout
from pilotnet.logs.writer import RecordingWriter
from pilotnet.model.roi import Roi
from pilotnet.options import DILATION_FRACTION, SHIFT_FRACTION, px_of_roi

SHIFTS = np.arange(-40, 41, 4)
CURVES = {"class1": SHIFTS * 1e-3, "class2": SHIFTS * 1e-4, "whole": SHIFTS * 1.2e-3}


def shift_panel(current: dict[str, int]) -> np.ndarray:
    test = np.full((66, 200, 3), 128, np.uint8)
    return monitor.compose_shift(test, None, 0.004, SHIFTS, CURVES, current, "caption")


def black_dot_pixels(panel: np.ndarray) -> int:
    """Pixels of the markers' black rims in the plot: nothing else there is as dark (the darkest
    text is grey 20)."""
    plot = panel[-300:]
    return int((plot.max(axis=2) < 15).sum())


def test_one_region_shifted_reads_on_its_curve_with_a_dot():
    text, combined = shift_readout(0.004, {"class1": 8, "class2": 0, "whole": 0}, "v")
    assert text == "steering at this shift: v" and not combined
    assert black_dot_pixels(shift_panel({"class1": 8, "class2": 0, "whole": 0})) > 0


def test_both_classes_shifted_name_the_combined_response_and_put_no_dot_on_the_curves():
    text, combined = shift_readout(0.004, {"class1": 8, "class2": -4, "whole": 0}, "v")
    assert combined and text.startswith("both shifted (Class 1 +8, Class 2 -4 px): v")
    assert "none of the curves" in text
    assert black_dot_pixels(shift_panel({"class1": 8, "class2": -4, "whole": 0})) == 0


def test_a_class_and_the_whole_image_shifted_are_combined_too():
    text, combined = shift_readout(0.0, {"class1": 8, "class2": 0, "whole": 4}, "v")
    assert combined and text.startswith("Class 1 and whole image shifted")


def test_the_combined_readout_fits_the_panel():
    panel = shift_panel({"class1": -192, "class2": 173, "whole": 0})
    assert panel.shape[1] == monitor.WIDTH


def test_the_curves_run_over_the_frame_relative_range_with_zero_among_them():
    assert list(shift_range(40)) == list(range(-40, 41, 4)), "the paper's shifts at 200 px"
    s = shift_range(64)
    assert s[0] == -64 and s[-1] == 64 and 0 in s and len(s) == 21


def test_sizes_are_the_papers_fractions_of_the_roi_width():
    assert frame_sizes(200) == (40, 30)
    assert frame_sizes(320) == (px_of_roi(SHIFT_FRACTION, 320), px_of_roi(DILATION_FRACTION, 320))
    assert frame_sizes(320) == (64, 48)


def write_small_drive(path, n=2, size=(320, 180)):
    with RecordingWriter(path, source="test drive") as w:
        for i, img in enumerate(road_frames(n)):
            w.add_frame(int(i * 40e6), cv2.resize(img, size), steering=0.0)
    return path


def test_sliders_and_dilation_follow_the_rois_pixel_width(tmp_path, viser_tab):
    shared = Shared.build([write_small_drive(tmp_path / "small.mcap")], sensitive_model())
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    w = session.widgets
    try:
        # The three sliders, then the dilation, are set one after another from the server's
        # thread: wait for the last of them.
        wait_for(
            lambda: (w.c1.max, w.c2.max, w.whole.min, w.dilation.value) == (64, 64, -64, 48),
            what="the sliders and the dilation to follow the 320-px frame",
        )
        assert (w.c1.min, w.c2.max, w.whole.min) == (-64, 64, -64)
        assert w.dilation.value == 48 and session.snapshot().dilation_px == 48
        a = session.rendered.analysis
        req = curve_request(session.rendered.key, a, None, 48)
        assert req.max_shift == 64 and req.shifts.max() == 64
        session.update(class1_shift=60)
        session.update(roi_override=Roi(0.0, 0.45, 0.5, 0.5))  # 160 px wide
        wait_for(lambda: w.c1.max == 32, what="the sliders to follow the narrower ROI")
        assert session.snapshot().class1_shift == 32, "a shift beyond the range is clamped"
        assert w.c1.value == 32
        assert session.snapshot().dilation_px == 24, "the default dilation follows"
        session.update(dilation_px=20)  # by hand (or from a link): kept from now on
        session.update(roi_override=Roi(0.0, 0.45, 1.0, 0.5))
        wait_for(lambda: w.c1.max == 64, what="the sliders to follow the wider ROI")
        assert session.snapshot().dilation_px == 20 and w.dilation.value == 20
    finally:
        close_and_join(session)
