"""Reading drive logs: every dialect users bring, exact pixels and times, steering as 1/r, damage."""

from __future__ import annotations

import math
import os
import warnings

import numpy as np
import pytest
from mcap.reader import NonSeekingReader
from mcap_dialects import (
    CHUNKS_WITHOUT_MESSAGE_INDEX,
    UNINDEXED,
    jpeg,
    pattern,
    write_json,
    write_protobuf,
    write_ros1,
    write_ros2,
)

from pilotnet import CorruptFrameError, RecordingError, RecordingWriter, Roi, open_recording
from pilotnet.logs.images import decode_compressed
from pilotnet.logs.index import McapIndex
from pilotnet.logs.reader import RecordingWarning
from pilotnet.logs.steering import align_steering
from pilotnet.logs.vehicle import Vehicle


def brute_force_align(frame_t, sample_t, values, max_gap):
    """Reference alignment by a plain loop: bracketing samples, linear interpolation."""
    out = []
    for t in frame_t:
        before = [(s, v) for s, v in zip(sample_t, values, strict=True) if s <= t]
        after = [(s, v) for s, v in zip(sample_t, values, strict=True) if s > t]
        if before and before[-1][0] == t:
            out.append(before[-1][1])
        elif before and after:
            (s0, v0), (s1, v1) = before[-1], after[0]
            out.append(v0 + (t - s0) / (s1 - s0) * (v1 - v0) if s1 - s0 <= max_gap else math.nan)
        elif before:
            s0, v0 = before[-1]
            out.append(v0 if t - s0 <= max_gap / 2 else math.nan)
        else:
            s1, v1 = after[0]
            out.append(v1 if s1 - t <= max_gap / 2 else math.nan)
    return np.array(out)


# --- dialects ---------------------------------------------------------------------------------


def test_ros2_compressed_png_gives_exact_rgb_pixels_times_and_ackermann_steering(tmp_path):
    """ROS 2 CompressedImage (PNG) and AckermannDriveStamped: frames, log times, pixels, and the
    road-wheel angle turned into tan(angle)/wheelbase at each frame's time."""
    p = tmp_path / "ros2.mcap"
    write_ros2(p, n=12)
    with open_recording(p, wheelbase_m=2.5) as rec:
        assert len(rec) == 12
        assert rec.camera_topic == "/camera/front/image_raw/compressed"
        assert rec.steering_topic == "/ackermann_cmd"
        assert list(rec.timestamps_ns) == [i * 50_000_000 for i in range(12)]
        assert (rec.width, rec.height) == (32, 24)
        assert rec.fps == pytest.approx(20.0)
        assert rec.duration_s == pytest.approx(0.55)
        for i in (0, 5, 11):
            f = rec[i]
            np.testing.assert_array_equal(f.image, pattern(i))
            # Frames fall on steering samples (every 20 ms) only every 100 ms; others interpolate.
            st = np.arange(0, 12 * 50_000_000 + 1, 20_000_000)
            vals = np.tan(np.float32(0.1 * np.sin(st / 1e9)).astype(np.float64)) / 2.5
            expected = brute_force_align([f.timestamp_ns], st, vals, 5e8)[0]
            assert f.steering == pytest.approx(expected, rel=1e-6)
        assert "vehicle" not in " ".join(rec.steering_source.assumptions)  # wheelbase was given


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_ros2_raw_images_come_back_rgb_whatever_the_byte_order(tmp_path, encoding):
    """sensor_msgs/Image in rgb8, bgr8, rgba8 and bgra8: the same RGB pixels each time."""
    p = tmp_path / f"{encoding}.mcap"
    write_ros2(p, n=3, raw_encoding=encoding)
    with open_recording(p) as rec:
        assert rec.camera_topic == "/camera/front/image_raw"
        np.testing.assert_array_equal(rec[2].image, pattern(2))


def test_mono8_becomes_three_equal_channels(tmp_path):
    """mono8 frames come back (H, W, 3) with R = G = B = the stored brightness."""
    p = tmp_path / "mono.mcap"
    write_ros2(p, n=2, raw_encoding="mono8")
    with open_recording(p) as rec:
        img = rec[1].image
        assert img.shape == (24, 32, 3)
        for c in range(3):
            np.testing.assert_array_equal(img[..., c], pattern(1)[..., 0])


def test_ros2_float_steering_topic_is_read_with_the_assumption_reported(tmp_path):
    """A bare std_msgs/Float32 named like steering is taken as a road-wheel angle, and `notes`
    say so; passing steering_unit='1/m' reads it as 1/r unchanged."""
    p = tmp_path / "float.mcap"
    write_ros2(p, n=5, float_steering=True, steering_angle=lambda t: 0.05, steering_ns=50_000_000)
    with open_recording(p) as rec:
        assert rec.steering_topic == "/vehicle/steering_angle"
        v = Vehicle()
        assert rec[2].steering == pytest.approx(
            math.tan(np.float32(0.05)) / v.wheelbase_m, rel=1e-6
        )
        text = " ".join(rec.notes)
        assert "assumed road-wheel angle" in text and "vehicle not in the log" in text
    with open_recording(p, steering_unit="1/m") as rec:
        assert rec[2].steering == pytest.approx(0.05, rel=1e-6)


def test_ros1_bgr8_log_like_udacity_real_car_data(tmp_path):
    """ROS 1 (mcap convert): a bgr8 Image comes back in RGB order; dbw_mkz SteeringReport's
    steering-wheel angle goes through the steering ratio and the wheelbase."""
    p = tmp_path / "ros1.mcap"
    write_ros1(p, n=6, wheel_angle=lambda t: 1.0)
    with open_recording(p, steering_ratio=16.0, wheelbase_m=2.0) as rec:
        assert rec.camera_topic == "/center_camera/image_color"
        assert rec.steering_topic == "/vehicle/steering_report"
        np.testing.assert_array_equal(rec[3].image, pattern(3))
        assert rec[3].steering == pytest.approx(math.tan(1.0 / 16.0) / 2.0, rel=1e-6)
        assert rec.timestamps_ns[0] == 1_479_425_000_000_000_000


def test_ros1_compressed_with_odd_format_string_is_sniffed(tmp_path):
    """A ROS 1 CompressedImage whose format says 'bgr8; png compressed bgr8' is decoded from its
    bytes (PNG), exactly."""
    p = tmp_path / "ros1c.mcap"
    write_ros1(p, n=3, raw_encoding=None)
    with open_recording(p) as rec:
        np.testing.assert_array_equal(rec[1].image, pattern(1))


@pytest.mark.parametrize("raw", [False, True])
def test_foxglove_protobuf_compressed_and_raw(tmp_path, raw):
    """foxglove.CompressedImage (PNG bytes labelled 'jpeg': the bytes win) and foxglove.RawImage."""
    p = tmp_path / "pb.mcap"
    write_protobuf(p, n=4, raw=raw)
    with open_recording(p) as rec:
        assert len(rec) == 4 and rec.steering_topic is None
        np.testing.assert_array_equal(rec[2].image, pattern(2))
        assert rec[2].steering is None
        assert np.isnan(rec.steering).all()
        # The stored bytes come back for compressed frames only; raw pixels have none.
        stored = rec.encoded_image(2)
        if raw:
            assert stored is None
        else:
            assert stored is not None and stored.startswith(b"\x89PNG")
            np.testing.assert_array_equal(decode_compressed(stored), pattern(2))


def test_foxglove_json_with_base64_images_and_json_steering(tmp_path):
    """Foxglove JSON: base64 PNG images; a JSON /steering topic with a 'curvature' key in 1/m."""
    p = tmp_path / "json.mcap"
    write_json(p, n=5)
    with open_recording(p) as rec:
        assert rec.camera_topic == "/cam/front" and rec.steering_topic == "/steering"
        np.testing.assert_array_equal(rec[4].image, pattern(4))
        np.testing.assert_allclose(rec.steering, 0.02 * rec.timestamps_ns / 1e9)


def test_project_layout_round_trip_with_metadata_labels_and_other_topics(tmp_path):
    """The project's own writer: ROI, vehicle and calibration from metadata; labels and a mask
    exact (PNG); predicted steering as JSON aligned to frames; the labels topic is not the camera."""
    from pilotnet.logs.vehicle import CameraCalibration

    p = tmp_path / "own.mcap"
    roi = Roi(0.1, 0.4, 0.8, 0.5)
    cal = CameraCalibration.from_fov(32, 24, 60)
    veh = Vehicle(2.7, 15.0, "test car", assumed=False)
    labels = [(pattern(i)[..., 1] // 40).astype(np.uint8) for i in range(4)]
    with RecordingWriter(p, roi=roi, vehicle=veh, calibration=cal, source="unit test") as w:
        for i in range(4):
            t = 1_000 + i * 100_000_000
            w.add_frame(t, pattern(i), steering=0.01 * i, speed=5.0, labels=labels[i])
            w.add_image("/saliency/mask", t, np.full((24, 32), i / 4, np.float32))
            w.add_json("/model/steering", t, {"inverse_turning_radius": -0.5 * i})
    with open_recording(p) as rec:
        assert rec.camera_topic == "/camera/image"
        assert rec.roi == roi and rec.calibration == cal and rec.vehicle == veh
        assert rec.metadata["pilotnet"]["source"] == "unit test"
        np.testing.assert_allclose(rec.steering, [0.0, 0.01, 0.02, 0.03])
        np.testing.assert_array_equal(rec.labels(2), labels[2])
        assert rec.image_at("/saliency/mask", 3)[0, 0] == round(0.75 * 255)
        assert rec.message_at("/model/steering", 1) == {"inverse_turning_radius": -0.5}
        # JPEG camera frames are close to, not equal to, the pixels written.
        assert np.abs(rec[1].image.astype(int) - pattern(1)).mean() < 3


def test_several_cameras_prefer_the_front_one_and_say_so(tmp_path):
    """With /cam/left, /cam/front and /cam/front_mask, the front camera is chosen and notes name
    the others; an explicit camera_topic wins."""
    p = tmp_path / "three.mcap"
    with RecordingWriter(p, camera_topic="/cam/left") as w:
        for i in range(3):
            for topic in ("/cam/left", "/cam/front", "/cam/front_mask"):
                w.add_image(topic, i * 10**8, pattern(i), format="png")
    # The writer named /cam/left in its metadata: that is a stated choice and wins.
    with open_recording(p) as rec:
        assert rec.camera_topic == "/cam/left"
    with open_recording(p, camera_topic="/cam/front") as rec:
        assert rec.camera_topic == "/cam/front"
    # Without metadata (a log from elsewhere) the name decides.
    q = tmp_path / "three_json.mcap"
    from mcap.writer import Writer
    from mcap_dialects import png

    with open(q, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foxglove.CompressedImage", "jsonschema", b"{}")
        import base64
        import json

        for topic in ("/cam/left", "/cam/front_mask", "/cam/front"):
            cid = w.register_channel(topic, "json", sid)
            w.add_message(
                cid, 0, json.dumps({"data": base64.b64encode(png(pattern(0))).decode()}).encode(), 0
            )
        w.finish()
    with open_recording(q) as rec:
        assert rec.camera_topic == "/cam/front"
        assert "/cam/left" in " ".join(rec.notes)


# --- steering alignment --------------------------------------------------------------------------


def test_align_steering_matches_a_brute_force_loop():
    """Interpolation, gaps and ends agree with a plain loop on irregular times."""
    rng = np.random.default_rng(1)
    st = np.cumsum(rng.integers(1, 300, 40)) * 1_000_000
    vals = rng.normal(size=40)
    frames = np.sort(rng.integers(-200, st[-1] // 1_000_000 + 200, 300)) * 1_000_000
    gap = 150_000_000
    got = align_steering(frames, st, vals, gap)
    want = brute_force_align(frames, st, vals, gap)
    np.testing.assert_allclose(got, want, equal_nan=True)
    assert np.isnan(got).any() and np.isfinite(got).any()  # both cases occur


def test_steering_array_equals_per_frame_steering(tmp_path):
    """`rec.steering` (all frames, one pass) equals `rec[i].steering` (two samples read each)."""
    p = tmp_path / "ros2.mcap"
    write_ros2(p, n=15, steering_ns=33_000_000)
    with open_recording(p) as rec:
        per_frame = [rec.steering_at(i) for i in range(len(rec))]
        np.testing.assert_allclose(rec.steering, per_frame)


# --- access patterns -----------------------------------------------------------------------------


def test_random_access_equals_sequential_order_across_many_chunks(tmp_path):
    """With chunks of a few frames each, frames read in random order equal the frames in time
    order; iteration yields len(rec) frames with increasing times."""
    p = tmp_path / "many.mcap"
    write_ros2(p, n=40, chunk_size=3000)
    with open_recording(p, cache_chunks=2) as rec:
        seq = list(rec)
        assert len(seq) == 40
        assert all(a.timestamp_ns < b.timestamp_ns for a, b in zip(seq, seq[1:], strict=False))
        for i in np.random.default_rng(0).permutation(40):
            np.testing.assert_array_equal(rec[int(i)].image, seq[i].image)
            np.testing.assert_array_equal(rec[int(i)].image, pattern(int(i)))


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_compressed_and_uncompressed_chunks_read_the_same(tmp_path, compression):
    """The project writer's three chunk compressions give the same frames."""
    p = tmp_path / f"{compression}.mcap"
    with RecordingWriter(p, compression=compression, chunk_size=4000) as w:
        for i in range(8):
            w.add_image("/camera/image", i * 10**8, pattern(i), format="png")
    with open_recording(p) as rec:
        for i in range(8):
            np.testing.assert_array_equal(rec[i].image, pattern(i))


@pytest.mark.parametrize("layout", ["unchunked", "chunks without message indexes"])
def test_unindexed_files_are_read_by_one_scan(tmp_path, layout):
    """A file with no chunks or summary, and one with chunks but no message indexes, give the
    same frames and steering as an indexed one."""
    kw = UNINDEXED if layout == "unchunked" else CHUNKS_WITHOUT_MESSAGE_INDEX
    p = tmp_path / "u.mcap"
    write_json(p, n=9, **kw)
    with open_recording(p) as rec:
        assert len(rec) == 9 and not rec.truncated
        assert rec.indexed == (layout != "unchunked")
        np.testing.assert_array_equal(rec[8].image, pattern(8))
        np.testing.assert_allclose(rec.steering, 0.02 * rec.timestamps_ns / 1e9)


def test_two_files_one_after_the_other_do_not_share_decoders(tmp_path):
    """Schema id 1 is an image in one file and Float32 steering in the other (the decoder-cache
    trap of shared factories): both read correctly, in either order, interleaved."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_ros2(a, n=4)  # schema 1 = CompressedImage, 2 = Ackermann
    from mcap_dialects import ROS2_COMPRESSED, ROS2_FLOAT32, png
    from mcap_ros2.writer import Writer

    with open(b, "wb") as f:
        w = Writer(f)
        s_float = w.register_msgdef("std_msgs/msg/Float32", ROS2_FLOAT32)  # id 1 here
        s_img = w.register_msgdef("sensor_msgs/msg/CompressedImage", ROS2_COMPRESSED)
        for i in range(4):
            t = i * 50_000_000
            w.write_message("/steering", s_float, {"data": 0.25}, log_time=t)
            hdr = {"stamp": {"sec": 0, "nanosec": t}, "frame_id": "c"}
            w.write_message(
                "/camera",
                s_img,
                {"header": hdr, "format": "png", "data": png(pattern(10 + i))},
                log_time=t,
            )
        w.finish()
    ra, rb = open_recording(a), open_recording(b, steering_unit="1/m")
    for i in range(4):
        np.testing.assert_array_equal(ra[i].image, pattern(i))
        np.testing.assert_array_equal(rb[i].image, pattern(10 + i))
        assert rb[i].steering == pytest.approx(0.25)
    ra.close()
    rb.close()


# --- damage --------------------------------------------------------------------------------------


def test_truncated_log_yields_its_complete_chunks_with_a_warning(tmp_path):
    """A recorder killed mid-write: the frames of every complete chunk come back, pixel-exact, as
    many as mcap's non-seeking reader finds, with a warning saying how many."""
    full = tmp_path / "full.mcap"
    write_ros2(full, n=60, chunk_size=4000)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    expected = 0
    with open(cut, "rb") as f:
        try:
            for _s, ch, _m in NonSeekingReader(f).iter_messages(log_time_order=False):
                expected += ch.topic.endswith("compressed")
        except Exception:
            pass
    assert 0 < expected < 60
    with pytest.warns(RecordingWarning, match=f"recovered {expected} frames"):
        rec = open_recording(cut)
    assert rec.truncated and len(rec) == expected
    for i in (0, expected - 1):
        np.testing.assert_array_equal(rec[i].image, pattern(i))
    rec.close()


def test_log_cut_before_its_first_chunk_is_an_error(tmp_path):
    """A file holding only the header and metadata: one RecordingError naming the file."""
    full = tmp_path / "full.mcap"
    write_ros2(full, n=20)
    cut = tmp_path / "short.mcap"
    cut.write_bytes(full.read_bytes()[:200])
    with pytest.raises(RecordingError, match="short.mcap"):
        open_recording(cut)


def test_corrupt_frame_is_reported_and_its_neighbours_stay_readable(tmp_path):
    """Frame 3 holds bytes that are not an image: rec[3] raises CorruptFrameError naming the frame;
    frames 2 and 4 read; iteration with skip_corrupt leaves out only frame 3."""
    p = tmp_path / "bad.mcap"
    write_protobuf(p, n=6, corrupt={3})
    with open_recording(p) as rec:
        with pytest.raises(CorruptFrameError, match="frame 3") as e:
            rec[3]
        assert e.value.index == 3 and "bad.mcap" in str(e.value)
        np.testing.assert_array_equal(rec[2].image, pattern(2))
        np.testing.assert_array_equal(rec[4].image, pattern(4))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RecordingWarning)
            got = [f.index for f in rec.iter_frames(skip_corrupt=True)]
        assert got == [0, 1, 2, 4, 5]
        with pytest.raises(CorruptFrameError):
            list(rec)


@pytest.mark.parametrize(
    "content, reason",
    [
        (b"", "empty file"),
        (b"#ROSBAG V2.0\n" + b"\0" * 100, "ROS 1 bag"),
        (b"SQLite format 3\0" + b"\0" * 100, "SQLite"),
        (os.urandom(4096), "not an MCAP file"),
        (b"\x89MCAP0\r\n" + os.urandom(200), ""),
    ],
)
def test_foreign_empty_or_garbage_files_raise_one_error_naming_the_file(tmp_path, content, reason):
    """Empty, foreign or garbage files: a RecordingError whose one-line message names the file."""
    p = tmp_path / "weird.mcap"
    p.write_bytes(content)
    with pytest.raises(RecordingError) as e:
        open_recording(p)
    msg = str(e.value)
    assert str(p) in msg and reason in msg and "\n" not in msg


def test_missing_file_and_unknown_topics(tmp_path):
    """No such file; a camera topic that is not there; a topic that is not images."""
    with pytest.raises(RecordingError, match="no such file"):
        open_recording(tmp_path / "nope.mcap")
    p = tmp_path / "ros2.mcap"
    write_ros2(p, n=2)
    with pytest.raises(RecordingError, match="no topic /front"):
        open_recording(p, camera_topic="/front")
    with pytest.raises(RecordingError, match="not images"):
        open_recording(p, camera_topic="/ackermann_cmd")


def test_index_out_of_range_and_negative_indices(tmp_path):
    """rec[-1] is the last frame; rec[len] raises IndexError."""
    p = tmp_path / "pb.mcap"
    write_protobuf(p, n=3)
    with open_recording(p) as rec:
        np.testing.assert_array_equal(rec[-1].image, pattern(2))
        with pytest.raises(IndexError):
            rec[3]


def test_recording_pickles_by_reopening(tmp_path):
    """A DataLoader worker gets its own file handle: a pickled recording reads the same frames."""
    import pickle

    p = tmp_path / "json.mcap"
    write_json(p, n=3)
    with open_recording(p) as rec:
        clone = pickle.loads(pickle.dumps(rec))
        np.testing.assert_array_equal(clone[1].image, rec[1].image)
        assert clone.steering_topic == rec.steering_topic
        clone.close()


def test_jpeg_frames_are_decoded_as_rgb(tmp_path):
    """A red JPEG frame comes back red (RGB, not OpenCV's BGR)."""
    p = tmp_path / "red.mcap"
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 255
    with RecordingWriter(p) as w:
        w.add_frame(0, jpeg(red))
    with open_recording(p) as rec:
        px = rec[0].image[8, 8]
        assert px[0] > 240 and px[1] < 15 and px[2] < 15


def test_copy_of_shared_mcap_is_untouched_by_reading(tmp_path):
    """Reading never writes: the file's bytes and modification time are unchanged."""
    p = tmp_path / "r.mcap"
    write_ros2(p, n=3)
    before = (p.read_bytes(), p.stat().st_mtime_ns)
    with open_recording(p) as rec:
        list(rec)
    assert (p.read_bytes(), p.stat().st_mtime_ns) == before


# --- more dialects and damage ---------------------------------------------------------------


def test_foxglove_sdk_log_with_json_steering(tmp_path):
    """A log written by the Foxglove SDK itself (CompressedImageChannel, a JSON channel)."""
    foxglove = pytest.importorskip(
        "foxglove", reason="the Foxglove SDK (foxglove-sdk) is not installed"
    )
    from foxglove.channels import CompressedImageChannel
    from foxglove.messages import CompressedImage, Timestamp
    from mcap_dialects import png

    p = tmp_path / "sdk.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(str(p), context=ctx):
        cam = CompressedImageChannel("/camera/front", context=ctx)
        steer = foxglove.Channel("/steering", context=ctx)
        for i in range(5):
            t = 10**9 + i * 50_000_000
            ts = Timestamp(sec=t // 10**9, nsec=t % 10**9)
            cam.log(
                CompressedImage(timestamp=ts, frame_id="cam", format="png", data=png(pattern(i))),
                log_time=t,
            )
            steer.log({"inverse_turning_radius": 0.01 * i}, log_time=t)
    with open_recording(p) as rec:
        assert len(rec) == 5 and rec.steering_topic == "/steering"
        np.testing.assert_array_equal(rec[3].image, pattern(3))
        np.testing.assert_allclose(rec.steering, 0.01 * np.arange(5))


def test_ros2idl_image_schema_is_read_with_the_builtin_definition(tmp_path):
    """A CompressedImage whose schema is ros2idl (which mcap-ros2-support cannot parse) decodes
    through the built-in ros2msg definition, and a note says so."""
    from mcap.writer import Writer
    from mcap_dialects import ROS2_COMPRESSED, png
    from mcap_ros2._dynamic import serialize_dynamic

    name = "sensor_msgs/msg/CompressedImage"
    encode = serialize_dynamic(name, ROS2_COMPRESSED)[name]
    p = tmp_path / "idl.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(
            name, "ros2idl", b"module sensor_msgs { module msg { struct CompressedImage { }; }; };"
        )
        cid = w.register_channel("/camera/image/compressed", "cdr", sid)
        for i in range(3):
            hdr = {"stamp": {"sec": 0, "nanosec": i}, "frame_id": "c"}
            w.add_message(
                cid, i, encode({"header": hdr, "format": "png", "data": png(pattern(i))}), i
            )
        w.finish()
    with open_recording(p) as rec:
        np.testing.assert_array_equal(rec[2].image, pattern(2))
        assert any("built-in ros2msg" in n for n in rec.notes)


def test_damaged_compressed_chunk_spoils_only_its_own_frames(tmp_path):
    """Zeroing one zstd chunk's data: its frames raise CorruptFrameError, every other frame reads."""
    p = tmp_path / "z.mcap"
    with RecordingWriter(p, compression="zstd", chunk_size=3000) as w:
        for i in range(30):
            w.add_image("/camera/image", i * 10**8, pattern(i), format="png")
    log = McapIndex(p)
    chunk = log.chunks[1]
    in_chunk = set(np.flatnonzero(log.topics["/camera/image"].chunk == 1).tolist())
    log.close()
    assert in_chunk and len(in_chunk) < 30
    data = bytearray(p.read_bytes())
    body_start = chunk.records_offset  # compressed data start: the records field of the chunk
    data[body_start : chunk.start + chunk.length] = bytes(chunk.start + chunk.length - body_start)
    p.write_bytes(bytes(data))
    with open_recording(p) as rec:
        for i in range(30):
            if i in in_chunk:
                with pytest.raises(CorruptFrameError):
                    rec[i]
            else:
                np.testing.assert_array_equal(rec[i].image, pattern(i))


def test_messages_out_of_log_time_order_and_one_topic_on_two_channels(tmp_path):
    """Frames written out of time order, on two channels of one topic (as ROS 1 conversions can
    have): one camera topic, frames sorted by log time."""
    import base64
    import json

    from mcap.writer import Writer
    from mcap_dialects import png

    p = tmp_path / "mixed.mcap"
    order = [3, 0, 4, 1, 2, 5]
    with open(p, "wb") as f:
        w = Writer(f, chunk_size=2500)
        w.start()
        sid = w.register_schema("foxglove.CompressedImage", "jsonschema", b"{}")
        chans = [w.register_channel("/cam", "json", sid), w.register_channel("/cam", "json", sid)]
        for k, i in enumerate(order):
            msg = {"data": base64.b64encode(png(pattern(i))).decode()}
            w.add_message(chans[k % 2], i * 10**8, json.dumps(msg).encode(), i * 10**8)
        w.finish()
    with open_recording(p) as rec:
        assert rec.camera_topics == ["/cam"] and len(rec) == 6
        assert list(rec.timestamps_ns) == [i * 10**8 for i in range(6)]
        for i in range(6):
            np.testing.assert_array_equal(rec[i].image, pattern(i))


def test_unsupported_raw_encoding_is_an_error_not_a_corrupt_frame(tmp_path):
    """A yuv422 RawImage is a RecordingError naming the encoding, not a CorruptFrameError."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer

    p = tmp_path / "yuv.mcap"
    with open(p, "wb") as f, Writer(f) as w:
        msg = RawImage(width=4, height=2, encoding="yuv422", step=8, data=bytes(16))
        w.write_message("/camera", msg, log_time=0, publish_time=0)
    rec = open_recording(p)
    with pytest.raises(RecordingError, match="yuv422") as e:
        rec.image(0)
    assert not isinstance(e.value, CorruptFrameError)
    rec.close()


def test_steering_of_a_range_equals_the_whole_array_slice(tmp_path):
    """steering_range(a, b), which reads only the samples around frames a..b, equals the slice of
    the whole-log array, and iter_frames over a range gives the same steering."""
    p = tmp_path / "ros2.mcap"
    write_ros2(p, n=30, steering_ns=37_000_000)
    with open_recording(p) as rec:
        part = rec.steering_range(7, 19)
        got = [f.steering for f in rec.iter_frames(7, 19)]
        np.testing.assert_allclose(part, rec.steering[7:19])
        np.testing.assert_allclose(got, rec.steering[7:19])


def test_calibration_from_a_ros2_camera_info_topic(tmp_path):
    """Without metadata, the intrinsics come from the first sensor_msgs/CameraInfo message."""
    from mcap_dialects import ROS2_COMPRESSED, png
    from mcap_ros2.writer import Writer

    from pilotnet.logs.index import BUILTIN_ROS2_MSGDEFS

    header = BUILTIN_ROS2_MSGDEFS["sensor_msgs/CompressedImage"].split("=" * 80 + "\n", 1)[1]
    info_def = (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
        "float64[9] k\nfloat64[9] r\nfloat64[12] p\n" + "=" * 80 + "\n" + header
    )
    p = tmp_path / "info.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        s_img = w.register_msgdef("sensor_msgs/msg/CompressedImage", ROS2_COMPRESSED)
        s_info = w.register_msgdef("sensor_msgs/msg/CameraInfo", info_def)
        hdr = {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "cam"}
        k = [400.0, 0.0, 16.0, 0.0, 400.0, 12.0, 0.0, 0.0, 1.0]
        info = {
            "header": hdr,
            "height": 24,
            "width": 32,
            "distortion_model": "plumb_bob",
            "d": [0.1, 0, 0, 0, 0],
            "k": k,
            "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
            "p": k[:3] + [0] + k[3:6] + [0] + k[6:] + [0],
        }
        w.write_message("/camera/camera_info", s_info, info, log_time=0)
        w.write_message(
            "/camera/image/compressed",
            s_img,
            {"header": hdr, "format": "png", "data": png(pattern(0))},
            log_time=0,
        )
        w.finish()
    with open_recording(p) as rec:
        cal = rec.calibration
        assert (cal.width, cal.height) == (32, 24) and cal.K == tuple(k) and cal.D[0] == 0.1
