"""Temporal stability: mask correlation between frames, with and without motion compensation."""

import math

import cv2
import numpy as np
import pytest

from pilotnet.explain.stability import correlation, frame_motion, mask_stability, shifted


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    noise = np.random.default_rng(seed).random((h, w))
    return cv2.GaussianBlur(noise, (0, 0), 1.0)


def test_correlation_equals_numpys_and_is_nan_for_a_flat_mask():
    rng = np.random.default_rng(0)
    a, b = rng.random((6, 9)), rng.random((6, 9))
    assert correlation(a, b) == pytest.approx(np.corrcoef(a.ravel(), b.ravel())[0, 1])
    assert math.isnan(correlation(a, np.ones_like(a)))
    valid = a > 0.5
    assert correlation(a, b, valid) == pytest.approx(np.corrcoef(a[valid], b[valid])[0, 1])


def test_a_still_scene_is_perfectly_stable():
    m = texture(66, 200)
    assert mask_stability(np.stack([m, m, m])).tolist() == pytest.approx([1.0, 1.0])


def test_frame_motion_finds_a_known_shift_and_compensation_undoes_it():
    """The view slides 3 px right and 1 px down; the mask slides with it."""
    big = texture(80, 230, seed=1)
    frames = np.stack([big[5:71, 10:210], big[4:70, 7:207]])  # second: content moved (+3, +1)
    masks = np.stack([cv2.GaussianBlur(f, (0, 0), 3.0) ** 2 for f in frames])
    dx, dy = frame_motion(frames[0], frames[1])
    assert (dx, dy) == pytest.approx((3.0, 1.0), abs=0.1)
    moved, inside = shifted(masks[0], dx, dy)
    assert not inside[:, :2].any() and not inside[0].any() and inside[2:, 5:].all()
    raw = mask_stability(masks)[0]
    comp = mask_stability(masks, frames, compensate=True)[0]
    assert comp > 0.98 and raw < 0.8


def test_frame_motion_on_a_real_road_frame():
    """A bundled dash-cam frame against a copy of itself moved by (-3, -1) pixels."""
    from pilotnet import load_model, open_recording, to_network_input

    rec = open_recording("recordings/udacity-lanelines-road/solidWhiteRight.mcap")
    y = to_network_input([rec.image(10)], rec.roi or load_model().roi)[0, 0].numpy()
    assert frame_motion(y[2:62, 5:190], y[1:61, 2:187]) == pytest.approx((3.0, 1.0), abs=0.1)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match=r"\(T, H, W\)"):
        mask_stability(np.zeros((66, 200)))
    with pytest.raises(ValueError, match="Y planes"):
        mask_stability(np.zeros((2, 6, 6)), compensate=True)
