"""The names and defaults the command line offers, free of heavy imports so `pilotnet --help` and
`pilotnet info` start without loading torch. The modules that use them import them from here, so
each value is written once.

Every value set is a `Literal` type, with its values as a tuple (`typing.get_args`), and
`check_choice` checks a value against it once, where it enters (a CLI argument, a public function).
"""

from __future__ import annotations

from typing import Literal, TypeVar, get_args

from pilotnet.errors import PilotNetError

# pilotnet.model.checkpoint: the --model value for a seeded random PilotNet (try the tools, no model).
UNTRAINED = "untrained"
UNTRAINED_SEED = 0

# pilotnet.explain.methods: the saliency methods. The registry there (`REGISTRY`) maps each of
# these names to its class and label, and refuses to load if the two disagree.
Method = Literal["visualbackprop", "gradient", "gradcam", "integrated_gradients"]
METHODS: tuple[Method, ...] = get_args(Method)
DEFAULT_METHOD: Method = "visualbackprop"
# Which evidence of a signed output the gradient methods show (see pilotnet.explain.saliency).
Sign = Literal["abs", "positive", "negative"]
SIGNS: tuple[Sign, ...] = get_args(Sign)
DEFAULT_SIGN: Sign = "abs"

# pilotnet.explain.shift
Fill = Literal["inpaint", "original", "black"]
FILLS: tuple[Fill, ...] = get_args(Fill)
DEFAULT_FILL: Fill = "inpaint"
Axis = Literal["x", "y"]
AXES: tuple[Axis, ...] = get_args(Axis)
DEFAULT_AXIS: Axis = "x"

# A model card's colour order and output unit (pilotnet.model.card).
Colour = Literal["RGB", "BGR", "YUV"]
COLOURS: tuple[Colour, ...] = get_args(Colour)
OutputUnit = Literal[
    "1/m",
    "road_wheel_rad",
    "road_wheel_deg",
    "steering_wheel_rad",
    "steering_wheel_deg",
    "normalized",
]
OUTPUT_UNITS: tuple[OutputUnit, ...] = get_args(OutputUnit)
DEFAULT_CLASS1_SHARE = 0.25  # share of the ROI that the default threshold makes Class 1
DEFAULT_DILATION_PX = 30  # the paper's dilation, in pixels

# Sizes that follow the frame: the paper's 30 px dilation and the shift test's +-40 px range are
# read as pixels of PilotNet's 200-pixel-wide input, so as fractions of the ROI's width (30 px is
# about half conv5's 61 px receptive field). `px_of_roi` turns a fraction into frame pixels.
DILATION_FRACTION = 30 / 200  # of the ROI width
SHIFT_FRACTION = 40 / 200  # the largest shift, of the ROI width


def px_of_roi(fraction: float, roi_width_px: int) -> int:
    """A size given as a fraction of the ROI's width, in whole frame pixels (at least 1)."""
    return max(1, int(round(fraction * roi_width_px)))


C = TypeVar("C", bound=str)


class ChoiceError(PilotNetError, ValueError):
    """A value outside its set (method, fill, axis, sign, unit); a ValueError for library callers."""


def check_choice(value: object, choices: tuple[C, ...], what: str) -> C:
    """`value` as one of `choices`, or ChoiceError naming `what` and every allowed value."""
    if not isinstance(value, str) or value not in choices:
        raise ChoiceError(f"{what} must be one of {', '.join(choices)}, not {value!r}")
    return value  # narrowed to C by the `in choices` test
