"""A model card: the preprocessing and output meaning that travel with a user's own model.

Other people's networks take their own crop, size, colour order and scaling, and output their
own quantity: 1/r, a steering-wheel or road-wheel angle, or a command normalised to [-1, 1]. The
card says all of it, so a frame is prepared for the model exactly as in its training, and its
output is turned into 1/r (what the monitor draws) through the bicycle model:

    [input]
    crop = [0.15, 0.47, 0.69, 0.28]   # left, top, width, height as fractions of the camera frame
    size = [68, 264]                  # height, width the network takes
    colour = "RGB"                    # RGB, BGR or YUV (BT.601, as preprocess.rgb_to_yuv)
    normalize = "none"                # done inside the model; see chain.Normalization

    [output]
    unit = "road_wheel_deg"           # 1/m, road_wheel_rad|deg, steering_wheel_rad|deg, normalized
    full_scale_deg = 25.0             # for "normalized": the road-wheel angle that 1.0 means
    wheelbase_m = 2.85                # for angles: the bicycle model's geometry
    steering_ratio = 14.8

It is stored inside an imported checkpoint and can sit beside the weights as `model.toml`.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from pilotnet.logs.vehicle import (
    DEFAULT_STEERING_RATIO,
    DEFAULT_WHEELBASE_M,
    Vehicle,
    road_wheel_to_inverse_radius,
    steering_wheel_to_inverse_radius,
)
from pilotnet.model.chain import Normalization
from pilotnet.model.preprocess import to_network_input
from pilotnet.model.roi import Roi
from pilotnet.options import COLOURS, OUTPUT_UNITS, Colour, OutputUnit

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class CardError(ValueError):
    """A card field that is missing, of the wrong type or outside its allowed values."""


@dataclass(frozen=True)
class InputSpec:
    """How a camera frame becomes the network's input."""

    crop: Roi = field(default_factory=Roi)
    size: tuple[int, int] = (66, 200)  # (height, width)
    colour: Colour = "YUV"
    normalize: str = "none"  # applied inside the model when it was a layer there; else here

    def __post_init__(self) -> None:
        h, w = self.size
        if not (1 <= h <= 4096 and 1 <= w <= 4096):
            raise CardError(f"input size {h}x{w} is not between 1x1 and 4096x4096")
        if self.colour not in COLOURS:
            raise CardError(f"colour {self.colour!r} is not one of {', '.join(COLOURS)}")
        Normalization.parse(self.normalize)  # raises ValueError naming the formats


@dataclass(frozen=True)
class OutputSpec:
    """What the network's one output value means."""

    unit: OutputUnit = "1/m"
    full_scale_deg: float | None = None  # "normalized": the road-wheel angle that 1.0 stands for
    wheelbase_m: float = DEFAULT_WHEELBASE_M
    steering_ratio: float = DEFAULT_STEERING_RATIO

    def __post_init__(self) -> None:
        if self.unit not in OUTPUT_UNITS:
            raise CardError(f"output unit {self.unit!r} is not one of {', '.join(OUTPUT_UNITS)}")
        if self.unit == "normalized" and not (self.full_scale_deg and self.full_scale_deg > 0):
            raise CardError("a normalized output needs full_scale_deg, the angle that 1.0 means")
        Vehicle(self.wheelbase_m, self.steering_ratio)  # positive, or ValueError

    def to_inverse_radius(self, value: np.ndarray | float) -> np.ndarray:
        """The network's output in 1/r (1/m, positive left) through the bicycle model."""
        v = np.asarray(value, np.float64)
        if self.unit == "1/m":
            return v
        if self.unit == "normalized":
            assert self.full_scale_deg is not None
            return road_wheel_to_inverse_radius(
                v * math.radians(self.full_scale_deg), self.wheelbase_m
            )
        angle = np.radians(v) if self.unit.endswith("_deg") else v
        if self.unit.startswith("road_wheel"):
            return road_wheel_to_inverse_radius(angle, self.wheelbase_m)
        return steering_wheel_to_inverse_radius(
            angle, Vehicle(self.wheelbase_m, self.steering_ratio)
        )

    def describe(self) -> str:
        if self.unit == "1/m":
            return "inverse turning radius 1/r (1/m)"
        if self.unit == "normalized":
            what = f"normalised steering, 1.0 = {self.full_scale_deg:g} deg at the road wheel"
        else:
            side, unit = self.unit.rsplit("_", 1)
            what = f"{side.replace('_wheel', '-wheel')} angle ({unit})"
        geo = f"wheelbase {self.wheelbase_m:g} m"
        if self.unit.startswith("steering_wheel"):
            geo += f", steering ratio {self.steering_ratio:g}:1"
        return f"{what}, shown as 1/r through a bicycle model ({geo})"


@dataclass(frozen=True)
class ModelCard:
    """The input and output specifications of one model."""

    input: InputSpec = field(default_factory=InputSpec)
    output: OutputSpec = field(default_factory=OutputSpec)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["input"]["crop"] = [
            self.input.crop.left,
            self.input.crop.top,
            self.input.crop.width,
            self.input.crop.height,
        ]
        d["input"]["size"] = list(self.input.size)
        d["output"] = {k: v for k, v in d["output"].items() if v is not None}
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "card") -> ModelCard:
        """A card from its dict (TOML or checkpoint); unknown keys and bad values are errors."""
        try:
            inp = _section(d, "input", InputSpec, source)
            if "crop" in inp:
                crop = inp["crop"]
                if not (isinstance(crop, list) and len(crop) == 4):
                    raise CardError("input.crop must be [left, top, width, height] as fractions")
                inp["crop"] = Roi(*(float(v) for v in crop))
            if "size" in inp:
                size = inp["size"]
                if not (
                    isinstance(size, list)
                    and len(size) == 2
                    and all(isinstance(v, int) for v in size)
                ):
                    raise CardError("input.size must be [height, width] in pixels")
                inp["size"] = (size[0], size[1])
            out = _section(d, "output", OutputSpec, source)
            return cls(InputSpec(**inp), OutputSpec(**out))
        except (CardError, TypeError, ValueError) as e:
            raise CardError(f"{source}: {e}") from None

    def to_toml(self) -> str:
        d = self.to_dict()
        lines = []
        for section in ("input", "output"):
            lines.append(f"[{section}]")
            for k, v in d[section].items():
                lines.append(f"{k} = {_toml_value(v)}")
            lines.append("")
        return "\n".join(lines)


def _section(d: dict, name: str, spec: type, source: str) -> dict:
    sec = d.get(name, {})
    if not isinstance(sec, dict):
        raise CardError(f"[{name}] must be a table")
    known = {f.name for f in fields(spec)}
    unknown = sorted(set(sec) - known)
    if unknown:
        raise CardError(
            f"[{name}] has unknown keys {', '.join(unknown)} (known: {', '.join(sorted(known))})"
        )
    return dict(sec)


def _toml_value(v: object) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def read_card(path: str | os.PathLike) -> ModelCard:
    """A card from a TOML file (`model.toml`); errors name the file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise CardError(f"{p}: not a readable TOML model card ({e})") from None
    return ModelCard.from_dict(data, str(p))


def card_beside(model_path: str | os.PathLike) -> Path | None:
    """`model.toml` or `<weights stem>.toml` in the weights' folder, if there is one."""
    p = Path(model_path)
    for candidate in (p.with_suffix(".toml"), p.parent / "model.toml"):
        if candidate.is_file():
            return candidate
    return None


def prepare_input(frames: np.ndarray | list[np.ndarray], spec: InputSpec) -> np.ndarray:
    """uint8 RGB camera frames (H, W, 3) -> float32 (B, C, h, w) as the model's card says, 0..255."""
    return to_network_input(frames, spec.crop, spec.size, spec.colour).numpy()
