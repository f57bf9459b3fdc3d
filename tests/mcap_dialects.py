"""Test helpers: small drive logs in each dialect users bring, written by the real writer libraries.

ROS 2 (mcap-ros2-support, CDR), ROS 1 as `mcap convert` leaves it (mcap-ros1-support), Foxglove
protobuf (mcap-protobuf-support + foxglove-schemas-protobuf) and Foxglove JSON (plain mcap Writer).
Each writer returns nothing; the tests read the files back through `open_recording`.
"""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

SEP = "=" * 80 + "\n"

ROS2_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
ROS2_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
ROS2_IMAGE = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
    "uint32 step\nuint8[] data\n" + SEP + ROS2_HEADER + SEP + ROS2_TIME
)
ROS2_COMPRESSED = (
    "std_msgs/Header header\nstring format\nuint8[] data\n" + SEP + ROS2_HEADER + SEP + ROS2_TIME
)
ROS2_ACKERMANN = (
    "std_msgs/Header header\nackermann_msgs/AckermannDrive drive\n"
    + SEP
    + "MSG: ackermann_msgs/AckermannDrive\nfloat32 steering_angle\nfloat32 steering_angle_velocity\n"
    "float32 speed\nfloat32 acceleration\nfloat32 jerk\n" + SEP + ROS2_HEADER + SEP + ROS2_TIME
)
ROS2_FLOAT32 = "float32 data\n"

ROS1_HEADER = "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
ROS1_IMAGE = (
    "Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n"
    "uint8[] data\n" + SEP + ROS1_HEADER
)
ROS1_COMPRESSED = "Header header\nstring format\nuint8[] data\n" + SEP + ROS1_HEADER
# As in Udacity's real-car dataset (dbw_mkz_msgs); the steering-wheel angle is in radians.
ROS1_STEERING_REPORT = (
    "Header header\nfloat32 steering_wheel_angle\nfloat32 steering_wheel_angle_cmd\n"
    "float32 steering_wheel_torque\nfloat32 speed\nbool enabled\nbool override\nbool driver\n"
    "bool timeout\n" + SEP + ROS1_HEADER
)


def pattern(i: int, h: int = 24, w: int = 32) -> np.ndarray:
    """A frame whose pixels say which frame and which channel they are: exact-pixel checks."""
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = (i * 7) % 256  # red
    img[..., 1] = np.arange(w, dtype=np.uint8)[None, :] * 3  # green ramps left to right
    img[..., 2] = np.arange(h, dtype=np.uint8)[:, None] * 5 + 1  # blue ramps top to bottom
    return img


def png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def jpeg(rgb: np.ndarray, quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    assert ok
    return buf.tobytes()


def _ros2_stamp(t_ns: int) -> dict:
    return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": "camera"}


def write_ros2(
    path: Path,
    n: int = 10,
    frame_ns: int = 50_000_000,
    raw_encoding: str | None = None,
    steering_angle=lambda t: 0.1 * math.sin(t),
    steering_ns: int = 20_000_000,
    image_schema_name: str = "sensor_msgs/msg/CompressedImage",
    topic: str = "/camera/front/image_raw/compressed",
    float_steering: bool = False,
    chunk_size: int = 1024 * 1024,
) -> None:
    """A ROS 2 bag as `ros2 bag record -s mcap` writes it: PNG CompressedImage (or raw Image with
    `raw_encoding`), and AckermannDriveStamped (road-wheel angle) or a Float32 /steering_angle."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        if raw_encoding:
            img_schema = w.register_msgdef(image_schema_name.replace("Compressed", ""), ROS2_IMAGE)
        else:
            img_schema = w.register_msgdef(image_schema_name, ROS2_COMPRESSED)
        if float_steering:
            st_schema = w.register_msgdef("std_msgs/msg/Float32", ROS2_FLOAT32)
        else:
            st_schema = w.register_msgdef(
                "ackermann_msgs/msg/AckermannDriveStamped", ROS2_ACKERMANN
            )
        events = [(i * frame_ns, "frame", i) for i in range(n)]
        events += [(k * steering_ns, "steer", k) for k in range(n * frame_ns // steering_ns + 1)]
        for t, what, i in sorted(events):
            if what == "frame":
                rgb = pattern(i)
                if raw_encoding:
                    data, enc, step = _raw_bytes(rgb, raw_encoding)
                    msg = {
                        "header": _ros2_stamp(t),
                        "height": rgb.shape[0],
                        "width": rgb.shape[1],
                        "encoding": enc,
                        "is_bigendian": 0,
                        "step": step,
                        "data": data,
                    }
                else:
                    msg = {"header": _ros2_stamp(t), "format": "png", "data": png(rgb)}
                w.write_message(
                    topic.replace("/compressed", "") if raw_encoding else topic,
                    img_schema,
                    msg,
                    log_time=t,
                )
            else:
                angle = float(steering_angle(t / 1e9))
                if float_steering:
                    w.write_message(
                        "/vehicle/steering_angle", st_schema, {"data": angle}, log_time=t
                    )
                else:
                    drive = {
                        "steering_angle": angle,
                        "steering_angle_velocity": 0.0,
                        "speed": 10.0,
                        "acceleration": 0.0,
                        "jerk": 0.0,
                    }
                    w.write_message(
                        "/ackermann_cmd",
                        st_schema,
                        {"header": _ros2_stamp(t), "drive": drive},
                        log_time=t,
                    )
        w.finish()


def _raw_bytes(rgb: np.ndarray, encoding: str) -> tuple[bytes, str, int]:
    if encoding == "rgb8":
        arr = rgb
    elif encoding == "bgr8":
        arr = rgb[..., ::-1]
    elif encoding == "rgba8":
        arr = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    elif encoding == "bgra8":
        arr = np.concatenate([rgb[..., ::-1], np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    elif encoding == "mono8":
        arr = rgb[..., 0]
    else:
        raise ValueError(encoding)
    arr = np.ascontiguousarray(arr)
    return arr.tobytes(), encoding, arr.shape[1] * (arr.shape[2] if arr.ndim == 3 else 1)


def ros1_class(type_name: str, text: str):
    """A genpy message class built from its definition, as mcap-ros1-support's writer needs."""
    from mcap_ros1._vendor.genpy import dynamic

    return dynamic.generate_dynamic(type_name, text)[type_name]


def write_ros1(
    path: Path,
    n: int = 10,
    frame_ns: int = 50_000_000,
    raw_encoding: str | None = "bgr8",
    wheel_angle=lambda t: 1.5 * math.sin(t),
    steering_ns: int = 20_000_000,
    t0_ns: int = 1_479_425_000_000_000_000,
) -> None:
    """A ROS 1 bag after `mcap convert`, like Udacity's real-car logs: /center_camera/image_color
    (raw Image) and /vehicle/steering_report (dbw_mkz_msgs/SteeringReport, steering-wheel angle)."""
    from mcap_ros1.writer import Writer

    Image = ros1_class("sensor_msgs/Image", ROS1_IMAGE)
    Compressed = ros1_class("sensor_msgs/CompressedImage", ROS1_COMPRESSED)
    Report = ros1_class("dbw_mkz_msgs/SteeringReport", ROS1_STEERING_REPORT)
    with open(path, "wb") as f:
        w = Writer(f)
        events = [(t0_ns + i * frame_ns, "frame", i) for i in range(n)]
        events += [
            (t0_ns + k * steering_ns, "steer", k) for k in range(n * frame_ns // steering_ns + 1)
        ]
        for t, what, i in sorted(events):
            if what == "frame":
                rgb = pattern(i)
                if raw_encoding:
                    data, enc, step = _raw_bytes(rgb, raw_encoding)
                    msg = Image(
                        height=rgb.shape[0],
                        width=rgb.shape[1],
                        encoding=enc,
                        is_bigendian=0,
                        step=step,
                        data=data,
                    )
                    topic = "/center_camera/image_color"
                else:
                    msg = Compressed(format="bgr8; png compressed bgr8", data=png(rgb))
                    topic = "/center_camera/image_color/compressed"
                msg.header.stamp.secs, msg.header.stamp.nsecs = t // 10**9, t % 10**9
                w.write_message(topic, msg, log_time=t)
            else:
                rep = Report(steering_wheel_angle=float(wheel_angle((t - t0_ns) / 1e9)), speed=12.0)
                w.write_message("/vehicle/steering_report", rep, log_time=t)
        w.finish()


def write_protobuf(
    path: Path,
    n: int = 10,
    frame_ns: int = 50_000_000,
    raw: bool = False,
    corrupt: set[int] = frozenset(),
) -> None:
    """A Foxglove SDK-style log: foxglove.CompressedImage (PNG) or foxglove.RawImage (rgb8) on
    /camera; frames in `corrupt` carry bytes that are not an image. No steering."""
    from mcap_protobuf.writer import Writer

    with open(path, "wb") as f, Writer(f) as w:
        for i in range(n):
            t = i * frame_ns
            rgb = pattern(i)
            ts = Timestamp(seconds=t // 10**9, nanos=t % 10**9)
            if raw:
                msg = RawImage(
                    timestamp=ts,
                    frame_id="cam",
                    width=rgb.shape[1],
                    height=rgb.shape[0],
                    encoding="rgb8",
                    step=rgb.shape[1] * 3,
                    data=rgb.tobytes(),
                )
            else:
                data = b"\xff\xd8\xff\xe0 this is not a jpeg" if i in corrupt else png(rgb)
                msg = CompressedImage(timestamp=ts, frame_id="cam", format="jpeg", data=data)
            w.write_message("/camera", msg, log_time=t, publish_time=t)


def write_json(
    path: Path, n: int = 10, frame_ns: int = 50_000_000, steering=lambda t: 0.02 * t, **writer_kw
) -> None:
    """A Foxglove JSON log: foxglove.CompressedImage with base64 PNG data, and a JSON /steering
    topic holding {"curvature": 1/m}. `writer_kw` reaches mcap's Writer (chunking, indexes)."""
    with open(path, "wb") as f:
        w = McapWriter(f, **writer_kw)
        w.start()
        img_schema = w.register_schema(
            "foxglove.CompressedImage", "jsonschema", json.dumps({"type": "object"}).encode()
        )
        st_schema = w.register_schema("steering", "jsonschema", b'{"type":"object"}')
        cam = w.register_channel("/cam/front", "json", img_schema)
        st = w.register_channel("/steering", "json", st_schema)
        for i in range(n):
            t = i * frame_ns
            msg = {
                "timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
                "frame_id": "cam",
                "format": "png",
                "data": base64.b64encode(png(pattern(i))).decode(),
            }
            w.add_message(cam, log_time=t, data=json.dumps(msg).encode(), publish_time=t)
            w.add_message(
                st,
                log_time=t,
                data=json.dumps({"curvature": steering(t / 1e9)}).encode(),
                publish_time=t,
            )
        w.finish()


UNINDEXED = dict(
    use_chunking=False,
    index_types=IndexType.NONE,
    repeat_channels=False,
    repeat_schemas=False,
    use_statistics=False,
    use_summary_offsets=False,
)
CHUNKS_WITHOUT_MESSAGE_INDEX = dict(
    index_types=IndexType.CHUNK, chunk_size=2000, compression=CompressionType.LZ4
)
