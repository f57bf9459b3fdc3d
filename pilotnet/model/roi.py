"""The region of interest: the part of the camera frame that the network sees, as fractions."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Roi:
    """Region of interest as fractions of the camera frame (left, top, width, height in 0..1).

    Fractions keep the ROI meaningful when a log's resolution differs from the training data's.
    The default keeps the road below the horizon of a typical forward camera, at PilotNet's 200:66
    aspect ratio for a 16:9 frame.
    """

    left: float = 0.0
    top: float = 0.45
    width: float = 1.0
    height: float = 0.5

    def __post_init__(self) -> None:
        ok = (
            0 <= self.left < 1
            and 0 <= self.top < 1
            and 0 < self.width <= 1 - self.left + 1e-9
            and 0 < self.height <= 1 - self.top + 1e-9
        )
        if not ok:
            raise ValueError(f"ROI {self} does not lie inside the frame (fractions 0..1)")

    def pixels(self, frame_width: int, frame_height: int) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) in frame pixels, end exclusive, at least 1 px each way."""
        x0 = int(round(self.left * frame_width))
        y0 = int(round(self.top * frame_height))
        x1 = max(x0 + 1, min(frame_width, int(round((self.left + self.width) * frame_width))))
        y1 = max(y0 + 1, min(frame_height, int(round((self.top + self.height) * frame_height))))
        return x0, y0, x1, y1

    @classmethod
    def from_pixels(
        cls, x: float, y: float, w: float, h: float, frame_width: int, frame_height: int
    ) -> Roi:
        return cls(x / frame_width, y / frame_height, w / frame_width, h / frame_height)

    @classmethod
    def parse(
        cls, text: str, frame_width: int | None = None, frame_height: int | None = None
    ) -> Roi:
        """'l,t,w,h' as fractions (all <= 1) or as pixels (needs the frame size)."""
        try:
            vals = [float(v) for v in text.split(",")]
        except ValueError:
            vals = []
        if len(vals) != 4:
            raise ValueError(f"ROI '{text}' must be four numbers: left,top,width,height")
        if all(v <= 1.0 for v in vals):
            return cls(*vals)
        if frame_width is None or frame_height is None:
            raise ValueError(f"ROI '{text}' is in pixels but the frame size is unknown")
        x, y, w, h = vals
        return cls.from_pixels(x, y, w, h, frame_width, frame_height)

    def to_dict(self) -> dict:
        return asdict(self)
