"""The monitor's combined images: what is drawn where, checked pixel by pixel."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch
from app_helpers import road_frames

from app import draw, monitor
from app.analysis import Analyzer
from app.geometry import GroundCamera
from app.monitor import FrameInfo
from pilotnet.model.network import PilotNet
from pilotnet.model.preprocess import Roi, mask_to_frame


@pytest.fixture(scope="module")
def analysis():
    torch.manual_seed(0)
    return Analyzer(PilotNet()).analyse(road_frames(1)[0], Roi(0.1, 0.5, 0.8, 0.4))


def test_roi_rectangle_is_pure_green_where_the_roi_lies(analysis):
    """Roi(0.1, 0.5, 0.8, 0.4) of a 960x540 frame: columns 96..863, rows 270..485, 3 px pure green."""
    cam = GroundCamera.default(960, 540)
    img = monitor.camera_view(analysis, cam, driver=None, width=960)
    assert img.shape == (540, 960, 3)
    green = np.all(img == draw.ROI_GREEN, axis=2)
    assert green[270:273, 100:860].all() and green[483:486, 100:860].all()
    assert green[275:480, 96:99].all() and green[275:480, 861:864].all()
    assert not green[:260].any() and not green[490:].any(), "nothing else pure green"


def test_the_drivers_straight_path_runs_down_the_middle(analysis):
    """Zero curvature under the default (centred) camera: the blue path is the centre column."""
    cam = GroundCamera.default(960, 540)
    img = monitor.camera_view(analysis, cam, driver=0.0, width=960)
    assert np.all(img == draw.DRIVER, axis=2).sum() > 50, "driver's straight path is drawn"
    # Driving straight, the driver's path runs down the middle column below the horizon.
    cols = np.nonzero(np.all(img[400:530] == draw.DRIVER, axis=2))[1]
    assert abs(cols.mean() - 480) < 4


def test_monitor_is_camera_readouts_then_salient_objects(analysis):
    """One image 960 wide: the frame (540), readouts (74), a label (24), the salient row."""
    info = FrameInfo("drive.mcap", 3, 10, 0.12, driver=0.01)
    img = monitor.compose_monitor(analysis, GroundCamera.default(960, 540), info)
    rh = int((960 - 8) / (200 / 66 + 960 / 540))
    assert img.shape == (540 + 74 + 24 + rh, 960, 3)
    np.testing.assert_array_equal(
        img[:540], monitor.camera_view(analysis, GroundCamera.default(960, 540), 0.01)
    )


def test_monitor_scales_a_frame_of_another_size_to_the_display_width():
    """A 1280x720 log: the camera view is the frame scaled to 960x540, drawn on in place."""
    torch.manual_seed(0)
    frame = cv2.resize(road_frames(1)[0], (1280, 720), interpolation=cv2.INTER_LINEAR)
    a = Analyzer(PilotNet()).analyse(frame, Roi(0.1, 0.5, 0.8, 0.4))
    cam = GroundCamera.default(1280, 720)
    img = monitor.compose_monitor(a, cam, FrameInfo("big.mcap", 0, 1, 0.0, driver=None))
    view = monitor.camera_view(a, cam, None)
    assert view.shape == (540, 960, 3)
    np.testing.assert_array_equal(img[:540], view)
    scaled = cv2.resize(frame, (960, 540), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(view[:200], scaled[:200])  # above the ROI and the paths
    assert np.all(view[270:273, 100:860] == draw.ROI_GREEN), "the ROI's top edge at display size"
    # Into the left part of a wider image (rows with a stride): the same view, nothing beside it.
    wide = np.zeros((540, 1200, 3), np.uint8)
    monitor.camera_view(a, cam, None, out=wide[:, :960])
    np.testing.assert_array_equal(wide[:, :960], view)
    assert not wide[:, 960:].any(), "nothing drawn beside the view"
    with pytest.raises(ValueError, match="camera view"):
        monitor.camera_view(a, cam, None, out=np.zeros((500, 960, 3), np.uint8))


def test_overlay_leaves_unmasked_pixels_dimmed_and_lights_masked_ones():
    rgb = np.full((4, 4, 3), 200, np.uint8)
    mask = np.zeros((4, 4), np.float32)
    mask[0, 0] = 1.0
    out = draw.overlay_mask(rgb, mask)
    assert out[1, 1].tolist() == [110, 110, 110]  # 200 * 0.55
    assert out[0, 0, 1] > 200 and out[0, 0, 0] < 100, "a fully salient pixel is green"


def blend_reference(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The overlay in float64: 0.55 * rgb * (1 - w) + LIT * w with w = 0.85 * clip(mask, 0, 1)."""
    w = 0.85 * np.clip(mask, 0, 1)[..., None]
    return 0.55 * rgb * (1 - w) + np.array(draw.LIT, np.float64) * w


def test_overlay_equals_the_blend_formula_to_one_grey_level():
    """The overlay against its formula computed in float64 (blend_reference)."""
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    mask = rng.uniform(-0.2, 1.2, (37, 53)).astype(np.float32)  # out of range clips to [0, 1]
    ref = blend_reference(rgb, mask)
    out = draw.overlay_mask(rgb, mask)
    assert out.dtype == np.uint8 and out.shape == rgb.shape
    assert np.abs(out.astype(np.float64) - ref).max() <= 1.0


def test_salient_row_is_the_blend_formula_at_display_size(analysis):
    """Left the ROI with its mask, right the frame with the mask mapped back, each compared with
    the float64 blend of the display-size image and mask. The ROI is blended at network size and
    then scaled (a ninth of the work), which may differ by a few grey levels at a mask's edges."""
    mask = np.zeros((66, 200), np.float32)
    mask[20:40, 30:90] = 1.0  # a hard edge: the worst case for blending before scaling
    mask[:, 120:] = np.linspace(0, 1, 80, dtype=np.float32)
    a = dataclasses.replace(analysis, mask=mask)
    row = monitor.salient_row(a)
    h, w = a.frame.shape[:2]
    rh = int((960 - 8) / (200 / 66 + w / h))
    rw = 960 - 8 - int(round(rh * w / h))
    fw = 960 - 8 - rw
    assert row.shape == (rh, 960, 3)
    left = blend_reference(draw.resize(a.roi_rgb, rw, rh), draw.resize(mask, rw, rh))
    err = np.abs(row[:, :rw].astype(np.float64) - left)
    assert err.max() <= 16 and err.mean() <= 0.5, (err.max(), err.mean())
    smooth = err[:, int(np.ceil(125 / 200 * rw)) :]  # away from the block, a smooth gradient
    assert smooth.max() <= 2, smooth.max()
    right = blend_reference(draw.resize(a.frame, fw, rh), mask_to_frame(mask, a.roi, fw, rh))
    assert np.abs(row[:, rw + 8 :].astype(np.float64) - right).max() <= 1.0
    lit = row[int(30 / 66 * rh), int(60 / 200 * rw)]
    assert lit[1] > 180 and lit[0] < 120, "the salient block is lit green"


def test_layers_build_up_reveals_one_intermediate_mask_per_step(analysis):
    """Step 0: no intermediate mask yet; step 5: all five and the final mask (Figure 3)."""
    a = analysis
    img0 = monitor.compose_layers(a, 0)
    img5 = monitor.compose_layers(a, 5)
    assert img0.shape == img5.shape and img0.shape[1] == 960
    right0, right5 = img0[:, 484:], img5[:, 484:]
    assert (right0 != draw.BACKGROUND).any(axis=2).mean() < (right5 != draw.BACKGROUND).any(
        axis=2
    ).mean()


def test_shift_panel_with_and_without_curves():
    test = np.zeros((66, 200, 3), np.uint8)
    outline = np.zeros((66, 200), bool)
    outline[20:40, 50:100] = True
    shifts = np.arange(-40, 41, 4)
    curves = {"class1": shifts * 1e-3, "class2": shifts * 1e-4, "whole": shifts * 1.2e-3}
    cur = {"class1": 8, "class2": 0, "whole": 0}
    full = monitor.compose_shift(test, outline, 0.01, shifts, curves, cur, "caption")
    pending = monitor.compose_shift(test, outline, 0.01, None, None, cur, "")
    assert full.shape == pending.shape and full.shape[1] == 960
    # The Class 1 outline is drawn in the paper's blue on the (black) test image.
    top = full[24 : 24 + 317]
    assert np.all(np.abs(top.astype(int) - draw.CLASS1) < 40, axis=2).sum() > 500


def test_placeholder_states_the_reason():
    img = monitor.placeholder("frame 3: corrupt", (320, 200))
    assert img.shape == (200, 320, 3)
    assert (np.abs(img.astype(int) - (255, 220, 120)).sum(axis=2) < 60).sum() > 50, (
        "the text is drawn"
    )


def test_steering_text_names_the_side_and_radius():
    assert monitor.steering_text(0.02) == "+0.0200 1/m (r 50 m left)"
    assert monitor.steering_text(-0.1) == "-0.1000 1/m (r 10 m right)"
    assert monitor.steering_text(0.0).endswith("(straight)")


@pytest.mark.parametrize("assumed", [True, False])
def test_a_long_recording_name_is_shortened_before_the_notes_and_bar_labels(assumed):
    """The strip's bottom line with a long name paints nothing where the short name's strip has
    the camera note and the bar's labels; the name keeps its start and end around '...'."""
    short = FrameInfo(recording="a.mcap", index=3, count=200, driver=0.01, camera_assumed=assumed)
    long = dataclasses.replace(short, recording="fleet_" + "x" * 150 + "_2024_05_17.mcap")
    s_img, l_img = (monitor.readout_strip(0.002, info) for info in (short, long))
    rows = slice(50, 74)  # the bottom line's rows, shared with the note and the bar's labels
    ink = (s_img[rows] != draw.BACKGROUND).any(axis=(0, 2))
    first_label = 400 + int(np.argmax(ink[400:]))  # the short line ends well before x = 400
    assert ink[400:].any()
    assert np.array_equal(l_img[rows, first_label - 4 :], s_img[rows, first_label - 4 :])
    assert (l_img[rows, :first_label] != s_img[rows, :first_label]).any(), "the name is drawn"


def test_fit_text_keeps_a_name_that_fits_and_shortens_one_that_does_not():
    assert draw.fit_text("a.mcap", 500, 0.45) == "a.mcap"
    cut = draw.fit_text("start_" + "m" * 100 + "_end.mcap", 200, 0.45)
    assert cut.startswith("start_") and cut.endswith("_end.mcap") and "..." in cut
    assert draw.text_width(cut, 0.45) <= 200


def test_the_layers_panel_opens_with_a_caption_saying_what_the_step_shows(analysis):
    """Step 0 shows conv5's averaged map only: its caption says so; each step has its own."""
    assert (
        monitor.build_up_caption(0)
        == "Build-up step 0 of 5: conv5's averaged map only, no mask yet"
    )
    assert monitor.build_up_caption(2).endswith("from conv5 down to conv4")
    assert monitor.build_up_caption(5).endswith("all intermediate masks and the final mask")
    img0, img5 = monitor.compose_layers(analysis, 0), monitor.compose_layers(analysis, 5)
    caption0, caption5 = img0[:24], img5[:24]
    assert (caption0 != draw.BACKGROUND).any(axis=2).mean() > 0.02, "a caption is written"
    assert (caption0 != caption5).any(), "the caption follows the step"
    # The column headings come below the caption, the same at every step.
    assert np.array_equal(img0[24:48], img5[24:48])
