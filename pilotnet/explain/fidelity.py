"""A shift-test score that is defined where the paper's slopes are not: each class's share of the
whole image's response, with the fit quality of every slope.

The paper reads its Figure 8 by eye: the Class 1 curve is "nearly as large" as the whole-image
curve and linear, the Class 2 curve much flatter. The slope ratios of `shift.fidelity` turn that
into numbers, but only while the curves are straight lines: on other people's footage the
whole-image curve can be flat (its slope near zero makes any ratio explode: "Class 2 = -14.58x")
or bend back (a least-squares slope through a curve that goes up and down again says little).

So the score here needs no straight line. With d_c(s) = c(s) - c(0), the change of curve c at
shift s from its unshifted value:

- **share** of Class k: the least-squares coefficient of d_k on d_whole over the same shifts,
  sum(d_k * d_whole) / sum(d_whole^2). It is 1 when the class's curve moves exactly as the whole
  image's does, 0 when it is flat or moves in a way unrelated to it, negative when it moves the
  other way. For straight lines through c(0) it equals the slope ratio; unlike that ratio it is
  defined for any whole-image curve that moves at all, monotonic or not.
- **size** of Class k: the mean |d_k| over the shifts against the mean |d_whole|: how much the
  class moves the steering at all, whatever the direction (the "area between the curve and its
  value at 0", per shift).
- **R^2** of each least-squares line: how well the paper's slopes describe the curves. A slope
  ratio whose whole-image R^2 is low should not be read.

When the whole image's mean |d_whole| is below `min_response` (output units, 1/m for PilotNet)
there is nothing to compare against: no score, and `reason` says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Below this mean change of the output (1/m) the whole-image curve counts as flat: a model that
# steers by the road moves 1/r tens of times more over the default shifts (README, "Fidelity").
DEFAULT_MIN_RESPONSE = 1e-4


@dataclass(frozen=True)
class ResponseScore:
    """Class 1 and Class 2 measured against the whole image over the same shifts."""

    class1_share: float  # coefficient of Class 1's change on the whole image's: paper expects ~1
    class2_share: float  # the same for Class 2: paper expects ~0
    class1_size: float  # mean |change| of Class 1 / the whole image's
    class2_size: float
    whole_response: float  # mean |change| of the whole-image curve, output units
    r2_class1: float  # R^2 of the least-squares line through each curve (NaN if flat)
    r2_class2: float
    r2_whole: float
    reason: str = ""  # empty when scored; else why there is no score

    @property
    def scored(self) -> bool:
        return not self.reason

    def describe(self) -> str:
        if not self.scored:
            return self.reason
        return (
            f"Class 1 share {self.class1_share:+.2f}, Class 2 share {self.class2_share:+.2f} "
            f"of the whole image's response (sizes {self.class1_size:.2f}, {self.class2_size:.2f}; "
            f"line fit R^2 whole {self.r2_whole:.2f})"
        )


def value_at_zero(shifts: np.ndarray, ys: np.ndarray) -> float:
    """The curve's value at shift 0: measured if 0 is among the shifts, else linearly interpolated."""
    order = np.argsort(shifts)
    return float(np.interp(0.0, shifts[order], ys[order]))


def r_squared(xs: np.ndarray, ys: np.ndarray) -> float:
    """Coefficient of determination of the least-squares line; NaN where ys (or xs) do not vary."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    yc = ys - ys.mean()
    ss_tot = float((yc * yc).sum())
    xc = xs - xs.mean()
    sxx = float((xc * xc).sum())
    if ss_tot <= 0.0 or sxx <= 0.0:
        return math.nan
    beta = float((xc * yc).sum()) / sxx
    resid = yc - beta * xc
    return 1.0 - float((resid * resid).sum()) / ss_tot


def response_score(
    shifts: np.ndarray,
    class1: np.ndarray,
    class2: np.ndarray,
    whole: np.ndarray,
    min_response: float = DEFAULT_MIN_RESPONSE,
) -> ResponseScore:
    """Shares and sizes of the Class 1 and Class 2 responses against the whole image's (see above)."""
    s = np.asarray(shifts, float)
    curves = [np.asarray(c, float) for c in (class1, class2, whole)]
    if any(c.shape != s.shape for c in curves) or s.size < 2:
        raise ValueError("shifts and the three curves must be 1-D arrays of one length >= 2")
    d1, d2, dw = (c - value_at_zero(s, c) for c in curves)
    r2 = [r_squared(s, c) for c in curves]
    whole_response = float(np.abs(dw).mean())
    if not math.isfinite(whole_response) or whole_response < min_response:
        reason = (
            f"whole image barely moves the steering here (mean change {whole_response:.2g} "
            f"< {min_response:.2g}): no score"
        )
        nan = math.nan
        return ResponseScore(nan, nan, nan, nan, whole_response, r2[0], r2[1], r2[2], reason)
    dww = float((dw * dw).sum())
    return ResponseScore(
        class1_share=float((d1 * dw).sum()) / dww,
        class2_share=float((d2 * dw).sum()) / dww,
        class1_size=float(np.abs(d1).mean()) / whole_response,
        class2_size=float(np.abs(d2).mean()) / whole_response,
        whole_response=whole_response,
        r2_class1=r2[0],
        r2_class2=r2[1],
        r2_whole=r2[2],
    )
