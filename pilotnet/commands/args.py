"""Argument types and output checks that the subcommands share: bounded numbers, formats, outputs.

An argparse `type=` that raises `argparse.ArgumentTypeError` makes argparse print one line naming
the option and exit 2 before any work starts, so a duration of 1e12 s, a NaN rate or a negative
count never reaches code that would hang or fail deep inside. Each bound is the largest value the
command can serve in bounded time and memory, not a guess at what users want.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from pilotnet.errors import PilotNetError
from pilotnet.options import px_of_roi


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (and exit 2, as argparse's do); the
    subcommands' parsers inherit it."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def bounded(
    kind: type,
    lo: float,
    hi: float,
    *,
    lo_open: bool = False,
    unit: str = "",
) -> Callable[[str], float | int]:
    """An argparse type: a finite `kind` (int or float) in [lo, hi] (or (lo, hi] if lo_open)."""
    left = "(" if lo_open else "["
    show = str if kind is int else (lambda v: f"{v:g}")
    where = f"in {left}{show(lo)}, {show(hi)}]{(' ' + unit) if unit else ''}"

    def parse(text: str) -> float | int:
        value = _number(text, kind)
        if value < lo or (lo_open and value == lo) or value > hi:
            raise argparse.ArgumentTypeError(f"{text} is out of range: expected a value {where}")
        return value

    parse.__name__ = "integer" if kind is int else "number"  # argparse names the type by it
    return parse


def positive_float(max: float, unit: str = "") -> Callable[[str], float]:
    """A finite float > 0 and <= max."""
    return bounded(float, 0.0, max, lo_open=True, unit=unit)


def nonnegative_float(max: float, unit: str = "") -> Callable[[str], float]:
    """A finite float >= 0 and <= max."""
    return bounded(float, 0.0, max, unit=unit)


def signed_float(limit: float, unit: str = "") -> Callable[[str], float]:
    """A finite float in [-limit, limit]."""
    return bounded(float, -limit, limit, unit=unit)


def int_range(lo: int, hi: int) -> Callable[[str], int]:
    """An integer in [lo, hi]."""
    return bounded(int, lo, hi)  # type: ignore[return-value]  # kind=int parses to an int


# Seeds feed numpy and torch generators, which take 0 .. 2**32 - 1 (numpy) and 2**63 - 1 (torch).
seed = int_range(0, 2**32 - 1)


def fraction(text: str) -> float:
    """A share strictly between 0 and 1."""
    value = _number(text, float)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{text} is out of range: expected a share in (0, 1)")
    return value


@dataclass(frozen=True)
class RoiSize:
    """A size from the command line: frame pixels (`30`) or a percentage of the ROI's width (`15%`)."""

    value: float  # pixels, or percent of the ROI width
    percent: bool

    def px(self, roi_width_px: int) -> int:
        """The size in frame pixels for a ROI `roi_width_px` frame pixels wide (0 stays 0)."""
        if not self.percent:
            return int(self.value)
        return 0 if self.value == 0 else px_of_roi(self.value / 100.0, roi_width_px)

    def __str__(self) -> str:
        return f"{self.value:g}%" if self.percent else f"{int(self.value)} px"


def roi_size(max_px: int, max_percent: float) -> Callable[[str], RoiSize]:
    """An argparse type: whole frame pixels in [0, max_px], or 'P%' of the ROI width, P in
    [0, max_percent]."""

    def parse(text: str) -> RoiSize:
        body = text.strip()
        if body.endswith("%"):
            value = _number(body[:-1].strip(), float)
            if not 0.0 <= value <= max_percent:
                raise argparse.ArgumentTypeError(
                    f"{text} is out of range: expected a percentage of the ROI width in "
                    f"[0, {max_percent:g}]%"
                )
            return RoiSize(float(value), True)
        try:
            px = _number(body, int)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is neither whole frame pixels (30) nor a percentage of the ROI width "
                "(15%)"
            ) from None
        if not 0 <= px <= max_px:
            raise argparse.ArgumentTypeError(
                f"{text} is out of range: expected frame pixels in [0, {max_px}] or a percentage "
                "of the ROI width such as 15%"
            )
        return RoiSize(float(px), False)

    parse.__name__ = "size"  # argparse names the type by it
    return parse


def check_roi_size(size: RoiSize, roi_width_px: int, max_px: int, option: str) -> int:
    """`size` in frame pixels for this ROI; PilotNetError where a percentage comes to more than
    `max_px` (the bound that keeps the work finite)."""
    px = size.px(roi_width_px)
    if px > max_px:
        raise PilotNetError(
            f"{option} {size}: {px} frame pixels of a {roi_width_px}-pixel-wide ROI, more than "
            f"the {max_px} allowed"
        )
    return px


def figure_formats(text: str) -> list[str]:
    """'png,svg' -> ['png', 'svg'], checked against the formats the figures can be written in."""
    from pilotnet.explain.figures import parse_formats

    try:
        return parse_formats(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


# --- outputs ---------------------------------------------------------------------------------


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output_file(
    path: Path, overwrite: bool, inputs: Iterable[Path] = (), option: str = "--out"
) -> None:
    """Refuse, before any work, an output file that cannot be written or must not be replaced:
    an existing folder, a file without --overwrite, one of the command's inputs, a missing or
    unwritable parent folder."""
    path = Path(path)
    for src in inputs:
        if _same_file(path, Path(src)):
            raise PilotNetError(f"{path}: {option} names an input of this command; choose another")
    if path.is_dir():
        raise PilotNetError(f"{path}: {option} is a folder; give a file name")
    if path.exists() and not overwrite:
        raise PilotNetError(f"{path}: already exists (pass --overwrite to replace it)")
    _check_writable_folder(path.parent if str(path.parent) else Path("."), path, option)


def check_output_folder(path: Path, option: str = "--out") -> None:
    """Refuse, before any work, an output folder that is a file or cannot be created or written."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PilotNetError(f"{path}: {option} is a file, not a folder")
    existing = path
    while not existing.exists():  # the nearest folder that exists is where mkdir will write
        if existing.parent == existing:
            break
        existing = existing.parent
    _check_writable_folder(existing, path, option)


def _check_writable_folder(folder: Path, target: Path, option: str) -> None:
    if not folder.exists():
        raise PilotNetError(f"{target}: folder {folder} does not exist")
    if not folder.is_dir():
        raise PilotNetError(f"{target}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PilotNetError(f"{target}: {option}: folder {folder} is not writable")


def os_error_line(e: OSError) -> str:
    """One line for an OSError: the file and the reason, without the errno noise."""
    name = e.filename if e.filename is not None else ""
    reason = e.strerror or str(e)
    return f"{name}: {reason}" if name else reason
