"""The explorer's per-frame analysis feeds the network exactly what training and evaluation do."""

from __future__ import annotations

import torch
from app_helpers import road_frames

from app.analysis import Analyzer
from pilotnet.model.network import PilotNet
from pilotnet.model.preprocess import Roi, crop_resize, to_network_input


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


def _arrays_in(obj, seen: set[int]) -> int:
    """Bytes of every distinct numpy array and tensor reachable through dataclass fields and lists."""
    import dataclasses

    import numpy as np

    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, torch.Tensor):
        return obj.element_size() * obj.nelement()
    if isinstance(obj, list | tuple):
        return sum(_arrays_in(o, seen) for o in obj)
    if dataclasses.is_dataclass(obj):
        fields = [getattr(obj, f.name) for f in dataclasses.fields(obj)]
        return sum(_arrays_in(o, seen) for o in fields + list(vars(obj).values()))
    return 0


def test_nbytes_counts_every_array_it_holds_and_the_frame_mask_before_it_exists():
    """What the frame cache charges an analysis: all its arrays, found by walking its fields, and
    the full-frame mask, which is charged before it is computed since it can be at any time."""
    torch.manual_seed(1)
    a = Analyzer(PilotNet().eval()).analyse(road_frames(1)[0], Roi())
    charged = a.nbytes
    assert "mask_frame" not in vars(a)
    _ = a.mask_frame  # now it is there, as the panels make it
    assert charged == _arrays_in(a, set())
    assert a.mask_frame.nbytes == 4 * 540 * 960
