"""The explorer's per-frame analysis feeds the network exactly what training and evaluation do."""

from __future__ import annotations

import torch
from app_helpers import road_frames

from app.analysis import Analyzer
from pilotnet.model import PilotNet
from pilotnet.preprocess import Roi, crop_resize, to_network_input


def test_analysis_input_and_prediction_match_the_library_preprocessing():
    """x is to_network_input(frame, roi) bit for bit, roi_rgb is crop_resize, and the prediction
    is the model's output on that input."""
    torch.manual_seed(1)
    model = PilotNet().eval()
    frame, roi = road_frames(1)[0], Roi(0.05, 0.45, 0.9, 0.45)
    a = Analyzer(model).analyse(frame, roi)
    want = to_network_input(frame, roi)
    assert torch.equal(a.x, want)
    assert (a.roi_rgb == crop_resize(frame, roi)).all()
    with torch.no_grad():
        assert a.prediction == float(model(want)[0, 0])
