"""Camera frame -> network input: crop the region of interest, resize to 200x66, RGB -> YUV; and back.

There is exactly one colour conversion in the project, `rgb_to_yuv` (OpenCV's COLOR_RGB2YUV, the
BT.601 matrix with U and V offset by 128). Training, inference, the shift test and the explorer all
go through `to_network_input`, so a model never sees one conversion in training and another in use.
PIL's "YCbCr" is a different matrix; OpenCV's imread gives BGR: neither is used here.
A user's own model takes its own size and channel order (`size`, `colour`; see
`pilotnet.model.steering.model_input`); the defaults are PilotNet's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from pilotnet.model.roi import Roi

if TYPE_CHECKING:  # torch is imported where a tensor is made: reading a log needs no torch
    import torch

INPUT_HEIGHT, INPUT_WIDTH = 66, 200
COLOR_SPACE = "YUV (OpenCV COLOR_RGB2YUV, BT.601, 0..255)"
PILOTNET_SIZE = (INPUT_HEIGHT, INPUT_WIDTH)


def rgb_to_yuv(rgb: np.ndarray) -> np.ndarray:
    """uint8 (H, W, 3) RGB -> uint8 (H, W, 3) YUV: the project's one colour conversion."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV)


def convert_colour(rgb: np.ndarray, colour: str = "YUV") -> np.ndarray:
    """uint8 (H, W, 3) RGB -> the channel order a model takes: "YUV" (PilotNet), "RGB" or "BGR"."""
    if colour == "YUV":
        return rgb_to_yuv(rgb)
    if colour == "BGR":
        return np.ascontiguousarray(rgb[..., ::-1])
    if colour == "RGB":
        return rgb
    raise ValueError(f"colour must be YUV, RGB or BGR, not {colour!r}")


def crop_resize(frame: np.ndarray, roi: Roi, size: tuple[int, int] = PILOTNET_SIZE) -> np.ndarray:
    """uint8 (H, W, 3) camera frame -> uint8 (h, w, 3) ROI at the network's size (66x200), RGB."""
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"expected a uint8 (H, W, 3) RGB frame, got {frame.dtype} {frame.shape}")
    x0, y0, x1, y1 = roi.pixels(frame.shape[1], frame.shape[0])
    crop = frame[y0:y1, x0:x1]
    # INTER_AREA averages when shrinking (no aliasing of lane markings), bilinear when enlarging.
    h, w = size
    shrinking = crop.shape[1] >= w and crop.shape[0] >= h
    interp = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(crop, (w, h), interpolation=interp)


def to_network_input(
    frames: np.ndarray | list[np.ndarray],
    roi: Roi,
    size: tuple[int, int] = PILOTNET_SIZE,
    colour: str = "YUV",
) -> torch.Tensor:
    """One frame (H, W, 3) or a batch of RGB uint8 frames -> float (B, 3, 66, 200) YUV planes 0..255."""
    import torch

    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        frames = [frames]
    planes = np.stack([convert_colour(crop_resize(f, roi, size), colour) for f in frames])
    return torch.from_numpy(planes).permute(0, 3, 1, 2).float().contiguous()  # (B, 3, 66, 200)


def roi_to_network_input(roi_rgb: np.ndarray, colour: str = "YUV") -> torch.Tensor:
    """Already-cropped uint8 (B, 66, 200, 3) or (66, 200, 3) RGB -> float (B, 3, 66, 200) YUV."""
    import torch

    if roi_rgb.ndim == 3:
        roi_rgb = roi_rgb[None]
    planes = np.stack([convert_colour(f, colour) for f in roi_rgb])
    return torch.from_numpy(planes).permute(0, 3, 1, 2).float().contiguous()


def mask_to_frame(mask: np.ndarray, roi: Roi, frame_width: int, frame_height: int) -> np.ndarray:
    """float (66, 200) mask -> float (H, W) over the camera frame, zero outside the ROI."""
    x0, y0, x1, y1 = roi.pixels(frame_width, frame_height)
    out = np.zeros((frame_height, frame_width), np.float32)
    out[y0:y1, x0:x1] = cv2.resize(
        mask.astype(np.float32), (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR
    )
    return out


def frame_scale(
    roi: Roi, frame_width: int, frame_height: int, size: tuple[int, int] = PILOTNET_SIZE
) -> tuple[float, float]:
    """Frame pixels per network pixel (x, y): converts a distance in one to the other."""
    x0, y0, x1, y1 = roi.pixels(frame_width, frame_height)
    return (x1 - x0) / size[1], (y1 - y0) / size[0]
