"""Mask summaries: centroid, spread and grid shares of masks whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pilotnet.analysis.summary import cell_of, mask_summaries, region_names


def test_a_single_lit_pixel_is_the_centroid_with_no_spread_and_all_the_share():
    m = np.zeros((1, 66, 200))
    m[0, 60, 190] = 0.7
    s = mask_summaries(m)
    assert s["centroid_x"][0] == pytest.approx(190.5 / 200)
    assert s["centroid_y"][0] == pytest.approx(60.5 / 66)
    assert s["spread_x"][0] == pytest.approx(0, abs=1e-7) and s["spread_y"][0] == pytest.approx(
        0, abs=1e-7
    )
    assert s["share_bottom_right"][0] == pytest.approx(1.0)
    assert sum(s[k][0] for k in region_names()) == pytest.approx(1.0)
    assert s["mask_mean"][0] == pytest.approx(0.7 / (66 * 200))


def test_a_uniform_mask_sits_in_the_middle_and_shares_by_pixel_count():
    s = mask_summaries(np.ones((2, 66, 200)))
    assert s["centroid_x"] == pytest.approx([0.5, 0.5]) and s["centroid_y"] == pytest.approx(
        [0.5, 0.5]
    )
    # The standard deviation of n evenly spaced pixel centres is sqrt((n^2 - 1) / 12) / n.
    assert s["spread_x"][0] == pytest.approx(math.sqrt((200**2 - 1) / 12) / 200)
    assert s["spread_y"][0] == pytest.approx(math.sqrt((66**2 - 1) / 12) / 66)
    # 200 columns by pixel centre: 67, 66, 67; 66 rows: 22 each.
    assert s["share_top_left"][0] == pytest.approx(67 * 22 / (200 * 66))
    assert s["share_middle_centre"][0] == pytest.approx(66 * 22 / (200 * 66))
    assert np.bincount(cell_of(200, 3)).tolist() == [67, 66, 67]


def test_a_mask_with_no_mass_has_no_centroid_spread_or_shares():
    s = mask_summaries(np.zeros((1, 66, 200)))
    assert s["mask_mean"][0] == 0
    assert all(math.isnan(s[k][0]) for k in ("centroid_x", "spread_y", "share_top_left"))


def test_two_halves_give_the_centroid_between_them_and_half_the_share_each():
    m = np.zeros((1, 66, 200))
    m[0, :, 0], m[0, :, 199] = 1.0, 1.0
    s = mask_summaries(m)
    assert s["centroid_x"][0] == pytest.approx(0.5)
    assert s["spread_x"][0] == pytest.approx((199.5 - 0.5) / 200 / 2)
    left = s["share_top_left"][0] + s["share_middle_left"][0] + s["share_bottom_left"][0]
    assert left == pytest.approx(0.5)


def test_a_grid_larger_than_the_mask_is_refused():
    with pytest.raises(ValueError, match="does not fit"):
        mask_summaries(np.ones((1, 2, 2)), rows=3)
