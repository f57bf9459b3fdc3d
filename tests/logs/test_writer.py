"""Writing drive logs: the Foxglove-ready layout as mcap's own reader sees it, and never losing files."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_dialects import jpeg, pattern
from mcap_protobuf.decoder import DecoderFactory

from pilotnet import RecordingError, RecordingWriter, Roi, open_recording
from pilotnet.atomic import STALE_AFTER_S, clean_stale_temporaries
from pilotnet.logs.reader import RecordingWarning
from pilotnet.logs.vehicle import CameraCalibration, Vehicle
from pilotnet.logs.writer import steering_schema


def read_all(path):
    """Every message as mcap's reader decodes it: (topic, schema name, schema encoding, log time, obj)."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                obj = json.loads(message.data)
            else:
                obj = DecoderFactory().decoder_for("protobuf", schema)(message.data)
            out.append((channel.topic, schema.name, schema.encoding, message.log_time, obj))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return out, meta


def test_layout_is_foxglove_schemas_with_steering_json_and_metadata(tmp_path):
    """Camera as foxglove.CompressedImage (protobuf), calibration as foxglove.CameraCalibration,
    steering as pilotnet.Steering JSON with the documented fields, metadata with ROI and vehicle."""
    p = tmp_path / "drive.mcap"
    cal = CameraCalibration.from_fov(32, 24, 90)
    with RecordingWriter(
        p, roi=Roi(), vehicle=Vehicle(2.9, 16.0, "van", False), calibration=cal, source="test"
    ) as w:
        for i in range(3):
            w.add_frame(
                i * 10**8, pattern(i), steering=0.001 * i, steering_wheel_angle=0.1, speed=3.0
            )
    msgs, meta = read_all(p)
    kinds = {(t, s, e) for t, s, e, _, _ in msgs}
    assert kinds == {
        ("/camera/image", "foxglove.CompressedImage", "protobuf"),
        ("/camera/calibration", "foxglove.CameraCalibration", "protobuf"),
        ("/vehicle/steering", "pilotnet.Steering", "jsonschema"),
    }
    img = next(o for t, *_, o in msgs if t == "/camera/image")
    assert img.format == "jpeg" and img.data[:3] == b"\xff\xd8\xff" and img.frame_id == "camera"
    calmsg = next(o for t, *_, o in msgs if t == "/camera/calibration")
    assert list(calmsg.K) == list(cal.K) and (calmsg.width, calmsg.height) == (32, 24)
    steer = [o for t, *_, o in msgs if t == "/vehicle/steering"]
    assert steer[2]["inverse_turning_radius"] == pytest.approx(0.002)
    assert steer[2]["timestamp"] == {"sec": 0, "nsec": 200_000_000}
    assert steer[2]["speed"] == 3.0 and steer[2]["road_wheel_angle"] is None
    schema = steering_schema()
    assert set(steer[0]) <= set(schema["properties"]) and set(schema["required"]) <= set(steer[0])
    m = meta["pilotnet"]
    assert m["format"] == "pilotnet-recording" and m["source"] == "test"
    assert json.loads(m["roi"]) == Roi().to_dict()
    assert json.loads(m["vehicle"])["wheelbase_m"] == 2.9


def test_encoded_bytes_are_stored_unchanged(tmp_path):
    """JPEG bytes handed to add_frame are the bytes in the file (no re-encoding of source data)."""
    p = tmp_path / "j.mcap"
    data = jpeg(pattern(4))
    with RecordingWriter(p) as w:
        w.add_frame(5, data)
    msgs, _ = read_all(p)
    assert msgs[0][4].data == data


def test_extra_images_and_json_topics(tmp_path):
    """add_image: PNG keeps a mono label exact, a float mask becomes 0..255; add_json names its
    schema; a topic keeps one schema."""
    p = tmp_path / "x.mcap"
    label = (np.arange(24 * 32).reshape(24, 32) % 5).astype(np.uint8)
    with RecordingWriter(p) as w:
        w.add_image("/camera/labels", 0, label)
        w.add_image(
            "/saliency/mask", 0, np.linspace(0, 1, 24 * 32, dtype=np.float32).reshape(24, 32)
        )
        w.add_json(
            "/model/steering", 0, {"inverse_turning_radius": 0.1}, schema_name="pilotnet.Steering"
        )
        with pytest.raises(ValueError, match="carries"):
            w.add_json("/camera/labels", 1, {"a": 1})
    msgs, _ = read_all(p)
    by_topic = {t: (s, o) for t, s, _, _, o in msgs}
    assert by_topic["/model/steering"][0] == "pilotnet.Steering"
    import cv2

    got = cv2.imdecode(
        np.frombuffer(by_topic["/camera/labels"][1].data, np.uint8), cv2.IMREAD_UNCHANGED
    )
    np.testing.assert_array_equal(got, label)
    mask = cv2.imdecode(
        np.frombuffer(by_topic["/saliency/mask"][1].data, np.uint8), cv2.IMREAD_UNCHANGED
    )
    assert mask[0, 0] == 0 and mask[-1, -1] == 255


def test_existing_file_is_never_overwritten_unless_asked(tmp_path):
    """A file at the target path survives a writer without overwrite=True; with it, it is replaced."""
    p = tmp_path / "keep.mcap"
    p.write_bytes(b"user data")
    with pytest.raises(RecordingError, match="already exists"):
        RecordingWriter(p)
    assert p.read_bytes() == b"user data"
    with RecordingWriter(p, overwrite=True) as w:
        w.add_frame(0, pattern(0))
    assert len(open_recording(p)) == 1
    assert sorted(x.name for x in tmp_path.iterdir()) == ["keep.mcap"]


def test_file_appearing_meanwhile_is_not_replaced(tmp_path):
    """If another program creates the target while we write, closing fails and keeps its file."""
    p = tmp_path / "race.mcap"
    w = RecordingWriter(p)
    w.add_frame(0, pattern(0))
    p.write_bytes(b"theirs")
    with pytest.raises(RecordingError, match="already exists"):
        w.close()
    assert p.read_bytes() == b"theirs"
    assert [x.name for x in tmp_path.iterdir()] == ["race.mcap"]


def test_an_error_while_writing_leaves_nothing_behind(tmp_path):
    """An exception inside the with-block removes the temporary file and creates no target."""
    p = tmp_path / "fail.mcap"
    with pytest.raises(ZeroDivisionError):
        with RecordingWriter(p) as w:
            w.add_frame(0, pattern(0))
            raise ZeroDivisionError("simulated failure while writing")
    assert list(tmp_path.iterdir()) == []


def test_a_killed_writer_leaves_a_readable_partial_log(tmp_path):
    """Before close, the temporary file already holds the complete chunks: a copy of it (what a
    crash leaves) opens with a truncation warning and its frames, metadata included."""
    p = tmp_path / "live.mcap"
    w = RecordingWriter(p, roi=Roi(0.0, 0.5, 1.0, 0.5), chunk_size=3000)
    for i in range(30):
        w.add_frame(i * 50_000_000, pattern(i), steering=0.0)
    w._file.flush()
    crash = tmp_path / "crash.mcap"
    shutil.copy(w._tmp, crash)
    w.abort()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rec = open_recording(crash)
    assert any(issubclass(c.category, RecordingWarning) for c in caught)
    assert rec.truncated and 0 < len(rec) <= 30
    assert list(rec.timestamps_ns) == [i * 50_000_000 for i in range(len(rec))]
    assert rec.roi == Roi(0.0, 0.5, 1.0, 0.5)  # the metadata record comes first
    rec.close()
    assert not p.exists()


def test_bad_frames_are_refused(tmp_path):
    """A float or grey frame, bytes that are no image, and a frame size change are errors."""
    with RecordingWriter(tmp_path / "b.mcap") as w:
        with pytest.raises(ValueError):
            w.add_frame(0, np.zeros((4, 4, 3), np.float32))
        with pytest.raises(ValueError):
            w.add_frame(0, b"hello")
        w.add_frame(0, pattern(0))
        with pytest.raises(ValueError, match="size changed"):
            w.add_frame(1, np.zeros((10, 10, 3), np.uint8))


def _dead_pid() -> int:
    """The id of a process that has exited (and been waited for)."""
    proc = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    return int(proc.stdout)


def test_a_writer_killed_outright_leaves_a_temporary_the_next_one_removes(tmp_path):
    """A recording process killed with SIGKILL leaves its `.name.PID-XXXXXXXX.tmp` beside the
    target (nothing under the target's name); the next writer there removes it, while the
    temporary of a writer still alive and other hidden files stay."""
    p = tmp_path / "drive.mcap"
    code = (
        "import sys, time\n"
        "from mcap_dialects import pattern\n"
        "from pilotnet.logs.writer import RecordingWriter\n"
        "w = RecordingWriter(sys.argv[1], chunk_size=3000)\n"
        "for i in range(40):\n"
        "    w.add_frame(i * 10**8, pattern(i))\n"
        "w._file.flush(); print('written', flush=True); time.sleep(60)\n"
    )
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(p)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": f"{root}:{root / 'tests'}"},
    )
    assert proc.stdout.readline().strip() == "written"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    left = [q.name for q in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(f".drive.mcap.{proc.pid}-") and not p.exists()
    alive = tmp_path / f".drive.mcap.{os.getppid()}-abcdefgh.tmp"
    alive.write_bytes(b"a writer still at work")
    other = tmp_path / ".drive.mcap.notes"
    other.write_text("the user's")
    with RecordingWriter(p) as w:
        w.add_frame(0, pattern(0))
    assert sorted(q.name for q in tmp_path.iterdir()) == sorted(
        ["drive.mcap", alive.name, other.name]
    )


def test_stale_temporaries_go_by_dead_writer_or_by_age(tmp_path):
    """A temporary in the folder whose writer's process is gone goes at once, whatever target it
    was for; one without a process id in its name (older versions) goes once older than
    STALE_AFTER_S, and only for the same target; the user's hidden files stay."""
    target = tmp_path / "v.mp4"
    dead = tmp_path / f".v.mp4.{_dead_pid()}-k2j4h5g6.tmp.mp4"
    unnamed_old = tmp_path / ".v.mp4.ab12cd34.tmp"
    unnamed_new = tmp_path / ".v.mp4.zz12cd34.tmp"
    other_target = tmp_path / f".w.mp4.{_dead_pid()}-k2j4h5g6.tmp"
    other_unnamed_old = tmp_path / ".w.mp4.ab12cd34.tmp"
    users = tmp_path / ".v.mp4.notes.tmp"
    for f in (dead, unnamed_old, unnamed_new, other_target, other_unnamed_old, users):
        f.write_bytes(b"x")
    old = time.time() - STALE_AFTER_S - 60
    for f in (unnamed_old, other_unnamed_old, users):
        os.utime(f, (old, old))
    removed = clean_stale_temporaries(target)
    assert sorted(removed) == sorted([dead, unnamed_old, other_target])
    assert unnamed_new.exists() and other_unnamed_old.exists() and users.exists()
