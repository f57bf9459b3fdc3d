"""What the log reader and writer share: the project's topic names, metadata record and formats.

Kept apart from `pilotnet.logs.writer` so that reading a log imports neither the writer nor
protobuf.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

FORMAT = "pilotnet-recording"
FORMAT_VERSION = 1
METADATA_NAME = "pilotnet"
STEERING_SCHEMA_NAME = "pilotnet.Steering"

CAMERA_TOPIC = "/camera/image"
CALIBRATION_TOPIC = "/camera/calibration"
STEERING_TOPIC = "/vehicle/steering"
LABELS_TOPIC = "/camera/labels"


def steering_schema() -> dict:
    """The JSON schema of the project's steering message (shipped in pilotnet/schemas/)."""
    text = (
        resources.files("pilotnet.logs")
        .joinpath(f"schemas/{STEERING_SCHEMA_NAME}.json")
        .read_text()
    )
    return json.loads(text)


def sniff_image_format(data: bytes) -> str | None:
    """'jpeg', 'png' or 'webp' from the first bytes (a message's `format` field is not trusted)."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "webp"
    return None


def get_field(msg: Any, name: str, default: Any = None) -> Any:
    """A message field by name, whether the decoder gave a dict (JSON) or an object."""
    if isinstance(msg, dict):
        return msg.get(name, default)
    return getattr(msg, name, default)
