"""Camera images from log messages: compressed (JPEG, PNG, WebP, sniffed from the bytes) or raw."""

from __future__ import annotations

import base64
import struct
from typing import Any

import cv2
import numpy as np

from pilotnet.logs.format import get_field, sniff_image_format
from pilotnet.logs.limits import DEFAULT_LIMITS

# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they carry the size.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class UnsupportedImageError(ValueError):
    """An image encoding this reader does not decode (not damage: every frame of the topic has it)."""


class ImageTooLargeError(ValueError):
    """An image whose header claims more pixels than the reader's limit allows."""


def _jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the largest frame header before the scan data."""
    pos, best = 2, None
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            # Stray bytes between segments: libjpeg skips them to the next marker, so do we.
            pos = data.find(b"\xff", pos)
            if pos < 0:
                break
            continue
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            pos += 2
            continue
        (length,) = struct.unpack_from(">H", data, pos + 2)
        if marker in _JPEG_SOF and pos + 9 <= len(data):
            h, w = struct.unpack_from(">HH", data, pos + 5)
            best = (w, h) if best is None or w * h > best[0] * best[1] else best
        if marker == 0xDA:  # start of scan: no more headers
            break
        pos += 2 + length
    if best is None:
        raise ValueError("jpeg data has no frame header (damaged or truncated)")
    return best


def _webp_size(data: bytes) -> tuple[int, int]:
    kind = data[12:16]
    if kind == b"VP8X" and len(data) >= 30:
        w = int.from_bytes(data[24:27], "little") + 1
        h = int.from_bytes(data[27:30], "little") + 1
        return w, h
    if kind == b"VP8L" and len(data) >= 25:
        bits = int.from_bytes(data[21:25], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if kind == b"VP8 " and len(data) >= 30:
        w, h = struct.unpack_from("<HH", data, 26)
        return w & 0x3FFF, h & 0x3FFF
    raise ValueError("webp data has no readable size header")


def compressed_size(data: bytes) -> tuple[int, int]:
    """(width, height) that a JPEG, PNG or WebP file's header claims, without decoding pixels."""
    fmt = sniff_image_format(data)
    if fmt == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ValueError("png data has no IHDR header (damaged or truncated)")
        return struct.unpack_from(">II", data, 16)
    if fmt == "webp":
        return _webp_size(data)
    if fmt == "jpeg":
        return _jpeg_size(data)
    raise ValueError(f"image data ({len(data)} bytes) is not JPEG, PNG or WebP")


def check_pixels(fmt: str, width: int, height: int, max_pixels: int) -> None:
    """Refuse an image before its pixels are allocated when it is over the limit."""
    if width * height > max_pixels:
        raise ImageTooLargeError(
            f"{fmt} header says {width}x{height} ({width * height / 1e6:.0f} megapixels), over the "
            f"limit of {max_pixels / 2**20:g} Mi pixels (raise max_image_pixels, --max-image-mp)"
        )


def decode_compressed(
    data: bytes | str, unchanged: bool = False, max_pixels: int = DEFAULT_LIMITS.max_image_pixels
) -> np.ndarray:
    """JPEG/PNG/WebP bytes (or base64 text, as Foxglove JSON has them) -> uint8 RGB (H, W, 3).

    `unchanged` keeps the stored channels (mono stays (H, W), 16-bit PNG stays uint16): label images.
    The header's size is checked against `max_pixels` before any pixel is decoded.
    """
    if isinstance(data, str):
        data = base64.b64decode(data)
    data = bytes(data)
    fmt = sniff_image_format(data)
    if fmt is None:
        raise ValueError(f"image data ({len(data)} bytes) is not JPEG, PNG or WebP")
    width, height = compressed_size(data)
    check_pixels(fmt, int(width), int(height), max_pixels)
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
    max_pixels: int = DEFAULT_LIMITS.max_image_pixels,
) -> np.ndarray:
    """A raw image message (rgb8, bgr8, rgba8, bgra8, mono8, mono16) -> uint8 RGB (H, W, 3)."""
    if encoding not in _RAW_CHANNELS:
        raise UnsupportedImageError(
            f"raw image encoding {encoding!r} is not supported (rgb8, bgr8, rgba8, bgra8, mono8, mono16)"
        )
    bpp = _RAW_CHANNELS[encoding]
    check_pixels(encoding, width, height, max_pixels)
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


def decode_image_message(
    kind: str, msg: Any, unchanged: bool = False, max_pixels: int = DEFAULT_LIMITS.max_image_pixels
) -> np.ndarray:
    """A decoded camera message of a CAMERA_KINDS kind -> uint8 image."""
    if kind == "compressed":
        return decode_compressed(get_field(msg, "data", b""), unchanged, max_pixels)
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
        max_pixels,
    )
