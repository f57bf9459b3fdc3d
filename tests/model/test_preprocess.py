"""Preprocessing: ROI crop, 200x66 resize, the one RGB -> YUV conversion, and masks back onto frames."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from pilotnet.model.preprocess import (
    Roi,
    crop_resize,
    frame_scale,
    mask_to_frame,
    rgb_to_yuv,
    to_network_input,
)

REPO = Path(__file__).resolve().parents[2]


def bt601_yuv(rgb: tuple[int, int, int]) -> np.ndarray:
    """BT.601 by hand: Y = .299R + .587G + .114B, U = .492(B - Y) + 128, V = .877(R - Y) + 128."""
    r, g, b = rgb
    y = 0.299 * r + 0.587 * g + 0.114 * b
    return np.array([y, 0.492 * (b - y) + 128, 0.877 * (r - y) + 128])


@pytest.mark.parametrize(
    "rgb", [(255, 0, 0), (0, 255, 0), (0, 0, 255), (128, 128, 128), (20, 200, 90)]
)
def test_rgb_to_yuv_is_the_bt601_matrix_on_rgb_input(rgb):
    """Pure red gives high V (so the input is read as RGB, not BGR), and the values match BT.601."""
    img = np.full((2, 2, 3), rgb, np.uint8)
    got = rgb_to_yuv(img)[0, 0].astype(float)
    np.testing.assert_allclose(got, np.clip(bt601_yuv(rgb), 0, 255), atol=1.5)


def test_there_is_one_colour_conversion_in_the_project():
    """No module but preprocess.py converts to YUV, so training and inference cannot diverge."""
    pattern = re.compile(r"COLOR_(RGB|BGR)2YUV|YCbCr|COLOR_(RGB|BGR)2YCrCb")
    offenders = []
    for folder in ("pilotnet", "app"):
        for path in (REPO / folder).rglob("*.py"):
            if path.name != "preprocess.py" and pattern.search(path.read_text()):
                offenders.append(str(path.relative_to(REPO)))
    assert offenders == []


def test_crop_resize_takes_the_roi_and_gives_66x200():
    """A frame whose ROI is white and the rest black crops to an all-white 66x200 image."""
    frame = np.zeros((360, 640, 3), np.uint8)
    roi = Roi(0.25, 0.5, 0.5, 0.25)
    x0, y0, x1, y1 = roi.pixels(640, 360)
    assert (x0, y0, x1, y1) == (160, 180, 480, 270)
    frame[y0:y1, x0:x1] = 255
    out = crop_resize(frame, roi)
    assert out.shape == (66, 200, 3) and out.dtype == np.uint8
    assert out.min() == 255


def test_network_input_is_batched_float_yuv_planes():
    """Two frames -> (2, 3, 66, 200) float, Y plane first, values 0..255."""
    frames = np.stack([np.full((360, 640, 3), v, np.uint8) for v in (0, 255)])
    x = to_network_input(frames, Roi())
    assert x.shape == (2, 3, 66, 200) and x.dtype.is_floating_point
    assert x[0, 0].max() == 0 and x[1, 0].min() == 255  # Y of black and white
    assert to_network_input(frames[0], Roi()).shape == (1, 3, 66, 200)


def test_mask_maps_back_onto_the_roi_of_the_frame():
    """A constant mask covers exactly the ROI's pixels of the frame and nothing outside."""
    roi = Roi(0.1, 0.4, 0.8, 0.5)
    out = mask_to_frame(np.ones((66, 200), np.float32), roi, 640, 360)
    x0, y0, x1, y1 = roi.pixels(640, 360)
    assert out.shape == (360, 640)
    assert out[y0:y1, x0:x1].min() == pytest.approx(1.0)
    assert out.sum() == pytest.approx((x1 - x0) * (y1 - y0))


def test_a_mask_pixel_lands_where_its_network_pixel_came_from():
    """The left half of the mask maps onto the left half of the ROI (no flip, no offset)."""
    roi = Roi(0.0, 0.5, 1.0, 0.5)
    mask = np.zeros((66, 200), np.float32)
    mask[:, :100] = 1
    out = mask_to_frame(mask, roi, 400, 200)
    assert out[150, 10] == 1 and out[150, 390] == 0 and out[50, 10] == 0


def test_frame_scale_converts_network_pixels_to_frame_pixels():
    """A 640-wide ROI is 3.2 frame pixels per network column."""
    sx, sy = frame_scale(Roi(0, 0.5, 1, 0.5), 640, 360)
    assert sx == pytest.approx(3.2) and sy == pytest.approx(180 / 66)


def test_roi_parses_fractions_and_pixels_and_refuses_nonsense():
    """'l,t,w,h' as fractions or pixels; outside the frame is an error that names the ROI."""
    assert Roi.parse("0,0.5,1,0.5") == Roi(0, 0.5, 1, 0.5)
    assert Roi.parse("0,180,640,180", 640, 360) == Roi(0, 0.5, 1, 0.5)
    with pytest.raises(ValueError, match="four numbers"):
        Roi.parse("1,2,3")
    with pytest.raises(ValueError, match="inside the frame"):
        Roi(0.5, 0.5, 0.8, 0.2)


def test_crop_refuses_a_non_rgb_frame():
    """A grey (H, W) array is not silently broadcast: a clear ValueError."""
    with pytest.raises(ValueError, match="RGB"):
        crop_resize(np.zeros((10, 10), np.uint8), Roi())
