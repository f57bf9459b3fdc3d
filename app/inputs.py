"""Values from the browser, checked on the server before they reach a tab's state or its work.

viser enforces neither a slider's min and max nor a dropdown's options: a crafted message sets
any value, cast to the widget's type (an int slider gets any int, a float one any float, NaN and
infinity included). A number outside the slider's range is clamped into it; one that is not
finite, or a choice that is not among the options, is refused (None), and the caller puts the
widget back to what the state says.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import TypeVar

S = TypeVar("S", bound=str)


def number(value: object, lo: float, hi: float) -> float | None:
    """`value` clamped to [lo, hi]; None unless it is a finite real number."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    if not math.isfinite(value):
        return None
    return min(max(value, lo), hi)


def slider(handle, hi: float | None = None) -> float | None:
    """A slider's value clamped to its range (and to `hi` when lower); None when refused."""
    top = handle.max if hi is None else min(handle.max, hi)
    return number(handle.value, handle.min, max(handle.min, top))


def choice(value: object, options: Collection[S]) -> S | None:
    """`value` when it is one of `options` (typed as they are: a `Literal` for a dropdown of
    `pilotnet.options` values), else None."""
    if not isinstance(value, str):
        return None
    return next((o for o in options if o == value), None)  # the option itself: typed as `options`


def index_range(value: object, last: int) -> tuple[int, int] | None:
    """A (first, last) pair of indices within 0..`last`, in order; None when it is not one."""
    if not isinstance(value, tuple | list) or len(value) != 2:
        return None
    ends = [number(v, 0, last) for v in value]
    if ends[0] is None or ends[1] is None:
        return None
    lo, hi = int(ends[0]), int(ends[1])
    return (lo, hi) if lo <= hi else None


def flag(value: object) -> bool | None:
    """A checkbox's value when it is a bool; None for anything else (a crafted 1 or "yes")."""
    return value if isinstance(value, bool) else None
