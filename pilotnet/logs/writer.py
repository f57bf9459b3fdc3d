"""Write drive logs in the project's MCAP layout, which Foxglove opens as it is, atomically.

Layout (topic: schema, encoding):

    /camera/image        foxglove.CompressedImage (protobuf)  the camera, JPEG (or the source's bytes)
    /camera/calibration  foxglove.CameraCalibration (protobuf) intrinsics, once at the first frame
    /vehicle/steering    pilotnet.Steering (jsonschema, json)  1/r, plus wheel angles and speed
    /camera/labels       foxglove.CompressedImage, PNG          ground-truth labels (synthetic drives)
    any other topic      foxglove.CompressedImage (PNG/JPEG) via `add_image`, JSON via `add_json`
    metadata "pilotnet"  format, topics, ROI, vehicle, calibration, source (JSON-encoded strings)

The metadata record is written first, so a log cut short by a crash still says what it is.
Output goes to a hidden temporary file next to the target and is renamed when complete; an existing
file is never replaced unless `overwrite=True`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from pilotnet.atomic import temporary_beside
from pilotnet.errors import RecordingError
from pilotnet.logs.format import (
    CALIBRATION_TOPIC,
    CAMERA_TOPIC,
    FORMAT,
    FORMAT_VERSION,
    LABELS_TOPIC,
    METADATA_NAME,
    STEERING_SCHEMA_NAME,
    STEERING_TOPIC,
    sniff_image_format,
    steering_schema,
)
from pilotnet.logs.vehicle import CameraCalibration, Vehicle
from pilotnet.model.roi import Roi

_COMPRESSION = {
    "none": CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}


def encode_image(image: np.ndarray, fmt: str = "jpeg", quality: int = 90) -> bytes:
    """uint8 (H, W, 3) RGB, (H, W, 4) RGBA or (H, W) mono -> JPEG or PNG bytes."""
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating):
            # Saliency masks arrive as floats in 0..1; a PNG stores them as 0..255.
            image = np.clip(np.nan_to_num(image) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        else:
            raise ValueError(f"expected a uint8 or float image, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 3 and image.shape[2] == 3:
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    elif image.ndim == 3 and image.shape[2] == 4:
        bgr = cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA)
    elif image.ndim == 2:
        bgr = image
    else:
        raise ValueError(f"expected an (H, W), (H, W, 3) or (H, W, 4) image, got {image.shape}")
    if fmt == "jpeg":
        if bgr.ndim == 3 and bgr.shape[2] == 4:
            raise ValueError("JPEG has no alpha channel: write RGBA images as PNG")
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    else:
        raise ValueError(f"image format must be 'jpeg' or 'png', got {fmt!r}")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {image.shape} image as {fmt}")
    return buf.tobytes()


def _timestamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def _json_time(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _opt_float(v: float | None) -> float | None:
    return None if v is None else float(v)


class RecordingWriter:
    """Context manager writing one drive log; see the module docstring for the layout.

    >>> with RecordingWriter("drive.mcap", roi=Roi(), source="my car") as w:
    ...     w.add_frame(t_ns, rgb, steering=0.01)         # 1/m, positive turns left
    ...     w.add_image("/saliency/mask", t_ns, mask, format="png")
    ...     w.add_json("/model/steering", t_ns, {"inverse_turning_radius": 0.012})
    """

    def __init__(
        self,
        path: str | os.PathLike,
        overwrite: bool = False,
        *,
        metadata: Mapping[str, Any] | None = None,
        roi: Roi | None = None,
        vehicle: Vehicle | None = None,
        calibration: CameraCalibration | None = None,
        source: str = "",
        camera_topic: str = CAMERA_TOPIC,
        steering_topic: str = STEERING_TOPIC,
        labels_topic: str = LABELS_TOPIC,
        calibration_topic: str = CALIBRATION_TOPIC,
        frame_id: str = "camera",
        jpeg_quality: int = 90,
        compression: str = "none",
        chunk_size: int = 1024 * 1024,
    ):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise RecordingError(f"{self.path}: already exists (pass overwrite=True to replace it)")
        if not self.path.parent.is_dir():
            raise RecordingError(f"{self.path}: folder {self.path.parent} does not exist")
        if compression not in _COMPRESSION:
            raise ValueError(
                f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}"
            )
        self.overwrite = overwrite
        self.camera_topic = camera_topic
        self.steering_topic = steering_topic
        self.labels_topic = labels_topic
        self.calibration_topic = calibration_topic
        self.frame_id = frame_id
        self.jpeg_quality = jpeg_quality
        self.calibration = calibration
        self.frames_written = 0
        self._calibration_written = False
        self._closed = False

        self._tmp = temporary_beside(self.path)
        self._file = open(self._tmp, "wb")
        # Statistics and chunk, message and metadata indexes are what the reader's random access
        # relies on; CRCs let it tell a damaged chunk from a damaged frame.
        self._mcap = Writer(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression]
        )
        self._mcap.start(profile="", library=f"pilotnet {FORMAT}/{FORMAT_VERSION}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._sequence: dict[int, int] = {}

        record = {
            "format": FORMAT,
            "version": str(FORMAT_VERSION),
            "camera_topic": camera_topic,
            "steering_topic": steering_topic,
            "labels_topic": labels_topic,
            "calibration_topic": calibration_topic,
            "source": source,
        }
        if roi is not None:
            record["roi"] = json.dumps(roi.to_dict())
        if vehicle is not None:
            record["vehicle"] = json.dumps(vehicle.to_dict())
        if calibration is not None:
            record["calibration"] = calibration.to_json()
        for k, v in (metadata or {}).items():
            record[str(k)] = v if isinstance(v, str) else json.dumps(v)
        self._mcap.add_metadata(METADATA_NAME, record)

    # --- channels ---------------------------------------------------------------------------
    def _protobuf_channel(self, topic: str, message_class: Any) -> int:
        name = message_class.DESCRIPTOR.full_name
        if name not in self._schemas:
            fds = build_file_descriptor_set(message_class)
            self._schemas[name] = self._mcap.register_schema(
                name=name, encoding=SchemaEncoding.Protobuf, data=fds.SerializeToString()
            )
        return self._channel(topic, name, MessageEncoding.Protobuf)

    def _json_channel(self, topic: str, schema_name: str, schema: Mapping | None) -> int:
        if schema_name not in self._schemas:
            if schema is None:
                schema = (
                    steering_schema() if schema_name == STEERING_SCHEMA_NAME else {"type": "object"}
                )
            self._schemas[schema_name] = self._mcap.register_schema(
                name=schema_name,
                encoding=SchemaEncoding.JSONSchema,
                data=json.dumps(schema).encode(),
            )
        return self._channel(topic, schema_name, MessageEncoding.JSON)

    def _channel(self, topic: str, schema_name: str, encoding: str) -> int:
        if topic in self._channels:
            cid, existing = self._channels[topic]
            if existing != schema_name:
                raise ValueError(
                    f"topic {topic} carries {existing}, cannot write {schema_name} on it"
                )
            return cid
        cid = self._mcap.register_channel(topic, encoding, self._schemas[schema_name])
        self._channels[topic] = (cid, schema_name)
        self._sequence[cid] = 0
        return cid

    def _write(self, cid: int, t_ns: int, data: bytes) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: the writer is already closed")
        t_ns = int(t_ns)
        if t_ns < 0:
            raise ValueError(f"timestamps are nanoseconds >= 0, got {t_ns}")
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._mcap.add_message(cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)

    # --- messages ---------------------------------------------------------------------------
    def add_frame(
        self,
        t_ns: int,
        image: np.ndarray | bytes,
        steering: float | None = None,
        *,
        road_wheel_angle: float | None = None,
        steering_wheel_angle: float | None = None,
        speed: float | None = None,
        labels: np.ndarray | bytes | None = None,
    ) -> None:
        """One camera frame at `t_ns`: RGB uint8 (H, W, 3) (JPEG-encoded) or encoded JPEG/PNG/WebP
        bytes (stored as they are); optional steering (1/m, positive left) and label image (PNG)."""
        if isinstance(image, np.ndarray):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise ValueError(
                    f"a camera frame is uint8 (H, W, 3) RGB, got {image.dtype} {image.shape}"
                )
            if self.calibration is None:
                self._check_size(image.shape[1], image.shape[0])
        self.add_image(self.camera_topic, t_ns, image, format="jpeg")
        if not self._calibration_written and self.calibration is not None:
            self._write_calibration(t_ns)
        if steering is not None:
            self.add_steering(
                t_ns,
                steering,
                road_wheel_angle=road_wheel_angle,
                steering_wheel_angle=steering_wheel_angle,
                speed=speed,
            )
        if labels is not None:
            self.add_image(self.labels_topic, t_ns, labels, format="png")
        self.frames_written += 1

    def _check_size(self, width: int, height: int) -> None:
        size = getattr(self, "_size", None)
        if size is None:
            self._size = (width, height)
        elif size != (width, height):
            raise ValueError(
                f"frame size changed from {size} to {(width, height)} on {self.camera_topic}"
            )

    def _write_calibration(self, t_ns: int) -> None:
        c = self.calibration
        assert c is not None
        msg = PbCalibration(
            timestamp=_timestamp(t_ns),
            frame_id=c.frame_id or self.frame_id,
            width=c.width,
            height=c.height,
            distortion_model=c.distortion_model,
            D=list(c.D),
            K=list(c.K),
            R=list(c.R),
            P=list(c.P),
        )
        cid = self._protobuf_channel(self.calibration_topic, PbCalibration)
        self._write(cid, t_ns, msg.SerializeToString())
        self._calibration_written = True

    def add_steering(
        self,
        t_ns: int,
        inverse_turning_radius: float,
        *,
        road_wheel_angle: float | None = None,
        steering_wheel_angle: float | None = None,
        speed: float | None = None,
        source: str | None = None,
        topic: str | None = None,
    ) -> None:
        """A pilotnet.Steering message (1/m, positive left; angles in rad; speed in m/s)."""
        obj: dict[str, Any] = {
            "timestamp": _json_time(int(t_ns)),
            "inverse_turning_radius": float(inverse_turning_radius),
            "road_wheel_angle": _opt_float(road_wheel_angle),
            "steering_wheel_angle": _opt_float(steering_wheel_angle),
            "speed": _opt_float(speed),
        }
        if source is not None:
            obj["source"] = source
        self.add_json(topic or self.steering_topic, t_ns, obj, schema_name=STEERING_SCHEMA_NAME)

    def add_image(
        self,
        topic: str,
        t_ns: int,
        image: np.ndarray | bytes,
        format: str = "png",
        frame_id: str | None = None,
    ) -> None:
        """An image as foxglove.CompressedImage on any topic: an array is encoded as `format`
        ('png' keeps pixels exact: labels, masks; 'jpeg' for camera views); bytes are kept as is."""
        if isinstance(image, (bytes, bytearray, memoryview)):
            data = bytes(image)
            fmt = sniff_image_format(data)
            if fmt is None:
                raise ValueError(f"{topic}: image bytes are not JPEG, PNG or WebP")
        else:
            data = encode_image(np.asarray(image), format, self.jpeg_quality)
            fmt = format
        msg = PbCompressedImage(
            timestamp=_timestamp(int(t_ns)),
            frame_id=frame_id or self.frame_id,
            data=data,
            format=fmt,
        )
        cid = self._protobuf_channel(topic, PbCompressedImage)
        self._write(cid, t_ns, msg.SerializeToString())

    def add_json(
        self,
        topic: str,
        t_ns: int,
        obj: Mapping[str, Any],
        schema_name: str | None = None,
        schema: Mapping[str, Any] | None = None,
    ) -> None:
        """A JSON message; `schema_name`/`schema` name and describe it (default: `<topic>` and a
        permissive object schema). The first call on a topic fixes its schema."""
        name = schema_name or topic.strip("/").replace("/", ".") or "json"
        cid = self._json_channel(topic, name, schema)
        self._write(cid, t_ns, json.dumps(obj, allow_nan=False).encode())

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """An extra MCAP metadata record (values that are not strings are JSON-encoded)."""
        self._mcap.add_metadata(
            name, {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in data.items()}
        )

    # --- closing ----------------------------------------------------------------------------
    def close(self) -> Path:
        """Finish the file (indexes, summary) and move it to its name; returns the path."""
        if self._closed:
            return self.path
        self._closed = True
        try:
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            if self.overwrite:
                os.replace(self._tmp, self.path)
            else:
                # A hard link fails if the name was taken meanwhile: never replaces a user's file.
                try:
                    os.link(self._tmp, self.path)
                except FileExistsError:
                    raise RecordingError(
                        f"{self.path}: already exists (pass overwrite=True to replace it)"
                    ) from None
                except OSError:
                    # Filesystems without hard links: check and rename.
                    if self.path.exists():
                        raise RecordingError(f"{self.path}: already exists") from None
                    os.replace(self._tmp, self.path)
                self._tmp.unlink(missing_ok=True)
        except BaseException:
            self.abort()
            raise
        return self.path

    def abort(self) -> None:
        """Drop the unfinished file; the target path is left untouched."""
        self._closed = True
        try:
            self._file.close()
        finally:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
