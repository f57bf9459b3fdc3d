"""The response score: each class's share of the whole image's response, defined without lines."""

import math

import numpy as np
import pytest
import torch

from pilotnet.explain.fidelity import r_squared, response_score, value_at_zero
from pilotnet.explain.shift import fidelity, shift_test

SHIFTS = np.arange(-40, 41, 4, dtype=float)


def test_straight_lines_through_zero_give_the_slope_ratios():
    """For lines the share is the paper's slope ratio, the size its magnitude, and R^2 is 1."""
    whole = 0.002 * SHIFTS + 0.01
    class1 = 0.0018 * SHIFTS + 0.01  # 0.9 of the whole image's slope
    class2 = -0.0002 * SHIFTS + 0.01  # -0.1
    score = response_score(SHIFTS, class1, class2, whole)
    slopes = fidelity(SHIFTS, class1, class2, whole)
    assert score.scored
    assert score.class1_share == pytest.approx(slopes.class1_rel) == pytest.approx(0.9)
    assert score.class2_share == pytest.approx(slopes.class2_rel) == pytest.approx(-0.1)
    assert score.class1_size == pytest.approx(0.9)
    assert score.class2_size == pytest.approx(0.1)
    assert score.r2_whole == pytest.approx(1.0)
    # mean |0.002 s| over s = -40..40 step 4: 0.002 * 4 * (2 * (1 + ... + 10)) / 21
    assert score.whole_response == pytest.approx(0.002 * 4 * 110 / 21)


def test_a_flat_whole_image_curve_gets_no_score_and_says_why():
    """Where the slope ratio divides by almost nothing, the score refuses instead."""
    rng = np.random.default_rng(0)
    whole = 0.01 + 1e-7 * rng.standard_normal(SHIFTS.size)
    class1 = 0.01 + 1e-3 * SHIFTS / 40
    score = response_score(SHIFTS, class1, np.full_like(SHIFTS, 0.01), whole)
    assert not score.scored
    assert math.isnan(score.class1_share) and math.isnan(score.class2_size)
    assert "whole image barely moves the steering here" in score.describe()
    assert "no score" in score.reason
    # The paper's ratio prints a meaningless large number for the same curves.
    assert abs(fidelity(SHIFTS, class1, class1, whole).class1_rel) > 10


def test_a_non_monotonic_response_is_scored_and_its_line_fit_is_poor():
    """A V-shaped response has a slope of 0, but Class 1 following it still scores 1."""
    whole = 1e-5 * SHIFTS**2  # symmetric: least-squares slope exactly 0
    class1 = 1e-5 * SHIFTS**2
    class2 = np.zeros_like(SHIFTS)
    score = response_score(SHIFTS, class1, class2, whole)
    assert score.scored
    assert score.class1_share == pytest.approx(1.0)
    assert score.class2_share == pytest.approx(0.0)
    assert score.r2_whole == pytest.approx(0.0, abs=1e-12)  # a line explains none of it
    assert math.isnan(score.r2_class2)  # a flat curve has nothing to explain
    # The paper's ratio divides rounding noise by rounding noise here.
    assert abs(fidelity(SHIFTS, class1, class2, whole).slope_whole) < 1e-15


def test_a_class_that_moves_the_other_way_has_a_negative_share_and_full_size():
    whole = 0.001 * SHIFTS
    score = response_score(SHIFTS, -whole, whole * 0.0, whole)
    assert score.class1_share == pytest.approx(-1.0)
    assert score.class1_size == pytest.approx(1.0)


def test_value_at_zero_interpolates_when_zero_is_not_a_shift():
    xs = np.array([-3.0, -1.0, 1.0, 3.0])
    assert value_at_zero(xs, 2 * xs + 5) == pytest.approx(5.0)
    assert value_at_zero(xs[::-1], (2 * xs + 5)[::-1]) == pytest.approx(5.0)


def test_r_squared_against_numpy_polyfit():
    rng = np.random.default_rng(1)
    ys = 0.3 * SHIFTS + rng.standard_normal(SHIFTS.size) * 5
    fit = np.polyval(np.polyfit(SHIFTS, ys, 1), SHIFTS)
    expected = 1 - ((ys - fit) ** 2).sum() / ((ys - ys.mean()) ** 2).sum()
    assert r_squared(SHIFTS, ys) == pytest.approx(expected)


def test_mismatched_curves_are_refused():
    with pytest.raises(ValueError, match="one length"):
        response_score(SHIFTS, SHIFTS[:-1], SHIFTS, SHIFTS)


class Constant(torch.nn.Module):
    """A model that ignores its input: the flat model of the issue."""

    def __init__(self) -> None:
        super().__init__()
        self.unused = torch.nn.Parameter(torch.zeros(1))  # shift_test reads the device from it

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.full((x.shape[0], 1), 0.01)


def test_the_shift_test_of_a_flat_model_gets_no_score():
    frame = np.random.default_rng(2).integers(0, 255, (66, 200, 3), dtype=np.uint8)
    mask = np.zeros((66, 200))
    mask[30:40, 80:120] = 1.0
    result = shift_test(Constant(), frame, mask=mask, shifts=range(-8, 9, 4))
    score = response_score(result.shifts, result.class1, result.class2, result.whole)
    assert not score.scored and score.whole_response == 0.0
