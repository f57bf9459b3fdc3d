"""Camera images from log messages: compressed (JPEG, PNG, WebP, sniffed from the bytes) or raw."""

from __future__ import annotations

import base64
from typing import Any

import cv2
import numpy as np

from pilotnet.logs.format import get_field, sniff_image_format


class UnsupportedImageError(ValueError):
    """An image encoding this reader does not decode (not damage: every frame of the topic has it)."""


def decode_compressed(data: bytes | str, unchanged: bool = False) -> np.ndarray:
    """JPEG/PNG/WebP bytes (or base64 text, as Foxglove JSON has them) -> uint8 RGB (H, W, 3).

    `unchanged` keeps the stored channels (mono stays (H, W), 16-bit PNG stays uint16): label images.
    """
    if isinstance(data, str):
        data = base64.b64decode(data)
    data = bytes(data)
    fmt = sniff_image_format(data)
    if fmt is None:
        raise ValueError(f"image data ({len(data)} bytes) is not JPEG, PNG or WebP")
    flag = cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR_RGB
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    if img is None:
        raise ValueError(f"{fmt} data ({len(data)} bytes) does not decode (damaged or truncated)")
    if unchanged and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


_RAW_CHANNELS = {
    "rgb8": 3,
    "bgr8": 3,
    "8UC3": 3,
    "rgba8": 4,
    "bgra8": 4,
    "mono8": 1,
    "8UC1": 1,
    "mono16": 2,
    "16UC1": 2,
}


def decode_raw(
    encoding: str,
    width: int,
    height: int,
    step: int,
    data: bytes,
    big_endian: bool = False,
    unchanged: bool = False,
) -> np.ndarray:
    """A raw image message (rgb8, bgr8, rgba8, bgra8, mono8, mono16) -> uint8 RGB (H, W, 3)."""
    if encoding not in _RAW_CHANNELS:
        raise UnsupportedImageError(
            f"raw image encoding {encoding!r} is not supported (rgb8, bgr8, rgba8, bgra8, mono8, mono16)"
        )
    bpp = _RAW_CHANNELS[encoding]
    step = step or width * bpp
    buf = np.frombuffer(bytes(data), np.uint8)
    if (
        width <= 0
        or height <= 0
        or step < width * bpp
        or buf.size < step * (height - 1) + width * bpp
    ):
        raise ValueError(
            f"{encoding} image {width}x{height} (step {step}) needs more than {buf.size} bytes"
        )
    if buf.size < step * height:
        buf = np.concatenate([buf, np.zeros(step * height - buf.size, np.uint8)])
    rows = buf[: step * height].reshape(height, step)[:, : width * bpp]
    if encoding in ("mono16", "16UC1"):
        img16 = (
            rows.copy()
            .view(">u2" if big_endian else "<u2")
            .reshape(height, width)
            .astype(np.uint16)
        )
        if unchanged:
            return img16
        mono = (img16 >> 8).astype(np.uint8)
        return np.repeat(mono[:, :, None], 3, axis=2)
    img = rows.reshape(height, width, bpp) if bpp > 1 else rows.reshape(height, width)
    if unchanged and encoding in ("rgb8", "rgba8", "mono8", "8UC1"):
        return img.copy()
    if encoding in ("rgb8",):
        return img.copy()
    if encoding in ("bgr8", "8UC3"):
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if encoding == "rgba8":
        return cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)
    if encoding == "bgra8":
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA if unchanged else cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)


def decode_image_message(kind: str, msg: Any, unchanged: bool = False) -> np.ndarray:
    """A decoded camera message of a CAMERA_KINDS kind -> uint8 image."""
    if kind == "compressed":
        return decode_compressed(get_field(msg, "data", b""), unchanged)
    data = get_field(msg, "data", b"")
    if isinstance(data, str):
        data = base64.b64decode(data)
    return decode_raw(
        str(get_field(msg, "encoding", "")),
        int(get_field(msg, "width", 0)),
        int(get_field(msg, "height", 0)),
        int(get_field(msg, "step", 0)),
        data,
        bool(get_field(msg, "is_bigendian", False)),
        unchanged,
    )
