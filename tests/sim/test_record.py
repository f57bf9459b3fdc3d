"""`pilotnet sim record` writes a real MCAP drive log: camera, steering, labels, state, metadata."""

import json

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from pilotnet.cli import main
from pilotnet.errors import PilotNetError
from pilotnet.sim.labels import Label
from pilotnet.sim.record import STATE_TOPIC, record
from pilotnet.sim.scenarios import SCENARIOS


@pytest.fixture(scope="module")
def drive_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "drive.mcap"
    record("grass-edge", seconds=1.0, seed=3, out=out, fps=5.0)
    return out


def test_log_holds_every_topic_once_per_frame(drive_log):
    with open(drive_log, "rb") as f:
        reader = make_reader(f)
        counts = {}
        for _schema, channel, _msg in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert counts["/camera/image"] == 5
    assert counts["/camera/labels"] == 5
    assert counts["/vehicle/steering"] == 5
    assert counts[STATE_TOPIC] == 5
    md = meta["pilotnet"]
    assert "positive = left" in md["steering_convention"]
    assert json.loads(md["roi"])["top"] == pytest.approx(0.3523)
    assert json.loads(md["label_classes"])["1"] == "lane_marking"
    assert json.loads(md["camera_mount"])["mount_height_m"] == 1.4


def test_labels_are_png_class_ids_matching_the_frame(drive_log):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    with open(drive_log, "rb") as f:
        for _s, _channel, msg in make_reader(f).iter_messages(topics=["/camera/labels"]):
            img = CompressedImage()
            img.ParseFromString(msg.data)
            assert img.format == "png"
            lab = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_UNCHANGED)
            assert lab.shape == (360, 640) and lab.dtype == np.uint8
            assert lab.max() <= max(Label) and (lab == Label.ROAD).mean() > 0.1
            break


def test_the_projects_reader_opens_it_with_roi_and_steering(drive_log):
    from pilotnet.logs.reader import open_recording

    with open_recording(drive_log) as rec:
        assert len(rec) == 5 and rec.roi is not None and rec.roi.top == pytest.approx(0.3523)
        frame = rec[2]
        assert frame.image.shape == (360, 640, 3) and abs(frame.steering) < 0.05


def test_record_never_replaces_a_file(tmp_path):
    out = tmp_path / "taken.mcap"
    out.write_bytes(b"mine")
    with pytest.raises(PilotNetError):
        record("grass-edge", seconds=0.2, seed=0, out=out, fps=5.0)
    assert out.read_bytes() == b"mine"


def test_cli_lists_scenarios_and_rejects_unknown_ones(tmp_path, capsys):
    assert main(["sim", "list"]) == 0
    listed = capsys.readouterr().out
    assert all(name in listed for name in SCENARIOS)
    assert (
        main(
            [
                "sim",
                "record",
                "--scenario",
                "moon",
                "--seconds",
                "1",
                "--out",
                str(tmp_path / "x.mcap"),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert "unknown scenario 'moon'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()


def test_cli_frame_writes_the_view_and_its_labels(tmp_path):
    out = tmp_path / "view.png"
    assert (
        main(
            [
                "sim",
                "frame",
                "--scenario",
                "grass-edge",
                "--seed",
                "1",
                "--s",
                "40",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    img = cv2.imread(str(out))
    lab = cv2.imread(str(tmp_path / "view.labels.png"))
    assert img.shape == (360, 640, 3) and lab.shape == (360, 640, 3)
    # Not replaced without --overwrite.
    assert main(["sim", "frame", "--scenario", "grass-edge", "--s", "40", "--out", str(out)]) == 1
