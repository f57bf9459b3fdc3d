"""Exports: the MP4 of the monitor, the analysed log Foxglove opens, names, and no partial files."""

from __future__ import annotations

import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from app_helpers import write_drive

from app import export
from app.analysis import Analyzer
from pilotnet.errors import PilotNetError
from pilotnet.logs.reader import open_recording
from pilotnet.model.network import PilotNet
from pilotnet.model.roi import Roi


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = PilotNet().eval()
    m.roi = Roi()
    return m


@pytest.fixture
def log(tmp_path):
    return write_drive(tmp_path / "drive.mcap", 6, corrupt={3})


def test_names_say_recording_frames_and_method():
    assert (
        export.figure_name("d.mcap", 7, "gradcam", "monitor", "png")
        == "d_frame00007_gradcam_monitor.png"
    )
    assert (
        export.video_name("a/d.mcap", 0, 9, "visualbackprop")
        == "d_frames00000-00009_visualbackprop_monitor.mp4"
    )
    assert (
        export.analysed_name("d.mcap", 2, 4, "gradient")
        == "d_frames00002-00004_gradient_analysed.mcap"
    )


def test_video_has_one_monitor_frame_per_log_frame(log, model, tmp_path):
    out = tmp_path / "v.mp4"
    seen = []
    export.export_video(log, out, model, 1, 4, progress=lambda d, t: seen.append((d, t)))
    cap = cv2.VideoCapture(str(out))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    assert len(frames) == 4 and frames[0].shape[1] == 960
    assert seen[-1] == (4, 4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap", "v.mp4"], (
        "no temporary left"
    )


def test_analysed_log_carries_predictions_and_masks(log, model, tmp_path):
    """Read back with the project's reader: predicted steering equals the model's, masks are PNG."""
    from pilotnet.logs.reader import RecordingWarning

    with pytest.warns(RecordingWarning, match=r"1 corrupt frames skipped \(3\)"):
        out = export.export_analysed(log, tmp_path / "a.mcap", model, 0, 5)
    analyzer = Analyzer(model)
    with open_recording(out) as rec, open_recording(log) as src:
        assert len(rec) == 5, "the corrupt frame 3 is skipped"
        assert export.MASK_TOPIC in rec.topics and export.SALIENT_TOPIC in rec.topics
        msg = rec.message_at(export.PREDICTED_TOPIC, 0)
        a = analyzer.analyse(src[0].image, Roi(), "visualbackprop")
        assert msg["inverse_turning_radius"] == pytest.approx(a.prediction, abs=1e-6)
        mask = rec.image_at(export.MASK_TOPIC, 0)
        assert mask.shape == (66, 200)
        np.testing.assert_allclose(mask / 255.0, a.mask, atol=1 / 255 + 1e-6)
        assert rec.steering_at(1) == pytest.approx(src.steering_at(1), abs=1e-9)
        # The camera frames are the source's bytes, not a re-encoding.
        assert rec.encoded_image(0) == src.encoded_image(0) is not None
        np.testing.assert_array_equal(rec.image(4), src.image(5))


def test_failures_leave_no_partial_file_and_never_overwrite(log, model, tmp_path):
    out = tmp_path / "v.mp4"
    out.write_bytes(b"user's file")
    with pytest.raises(PilotNetError, match="already exists"):
        export.export_video(log, out, model)
    assert out.read_bytes() == b"user's file"
    with pytest.raises(PilotNetError, match="outside the log's frames"):
        export.export_video(log, tmp_path / "w.mp4", model, 2, 99)

    def boom(done, total):
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        export.export_analysed(log, tmp_path / "x.mcap", model, progress=boom)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap", "v.mp4"]


def test_corrupt_frame_becomes_a_placeholder_with_the_reason(log, model):
    with open_recording(log) as rec:
        img = export.monitor_frame(rec, 3, Analyzer(model), Roi(), "visualbackprop", "drive.mcap")
    assert img.shape[1] == 960
    assert (np.abs(img.astype(int) - (255, 220, 120)).sum(axis=2) < 60).sum() > 100


def test_paper_figures_as_bytes(model):
    from app_helpers import road_frames

    a = Analyzer(model).analyse(road_frames(1)[0], Roi(), "visualbackprop")
    png, ext = export.figure_bytes("mask_creation", "png", model, a)
    assert ext == "png" and cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR) is not None
    svg, _ = export.figure_bytes("salient_objects", "svg", model, a)
    assert svg.lstrip().startswith(b"<?xml")
    text, ext = export.figure_bytes("shift_csv", "png", model, a)
    rows = text.decode().strip().splitlines()
    assert ext == "csv" and rows[0] == "shift_x_px,class1,class2,whole" and len(rows) == 22
    with pytest.raises(PilotNetError):
        export.figure_bytes("nope", "png", model, a)


def test_video_is_h264_that_browsers_play(log, model, tmp_path):
    """The MP4 holds H.264 (yuv420p), one frame per log frame at the log's rate, probed with PyAV
    (mp4v, which browsers do not play, was written before)."""
    import av

    out = export.export_video(log, tmp_path / "v.mp4", model, 0, 5)
    with av.open(str(out)) as c:
        v = c.streams.video[0]
        assert v.codec_context.name == "h264" and v.codec_context.pix_fmt == "yuv420p"
        decoded = [f.to_ndarray(format="rgb24") for f in c.decode(v)]
        assert float(v.average_rate) == pytest.approx(25.0)
    assert len(decoded) == 6 and decoded[0].shape[1] == 960


def test_a_log_whose_every_frame_is_corrupt_exports_nothing(model, tmp_path):
    """Every frame corrupt: video and analysed exports fail with one PilotNetError naming the log
    and the range; no output, no temporary (a 0-frame log was written, exit 0, before)."""
    bad = write_drive(tmp_path / "bad.mcap", 3, corrupt={0, 1, 2})
    with pytest.raises(PilotNetError, match=r"bad.mcap: every frame of 0..2 is corrupt"):
        export.export_analysed(bad, tmp_path / "a.mcap", model)
    with pytest.raises(PilotNetError, match=r"every frame of 0..2 is corrupt"):
        export.export_video(bad, tmp_path / "v.mp4", model)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]


def test_an_export_never_replaces_its_input(log, model, tmp_path):
    """`--out` naming the input log (by its name, a relative path, or a hard link), even with
    overwrite: refused before anything is written; the log keeps every byte."""
    before = log.read_bytes()
    link = tmp_path / "link.mcap"
    os.link(log, link)
    for target in (log, link, tmp_path / "." / "drive.mcap"):
        with pytest.raises(PilotNetError, match="never replaces an input"):
            export.export_analysed(log, target, model, overwrite=True)
        with pytest.raises(PilotNetError, match="never replaces an input"):
            export.export_video(log, target, model, overwrite=True)
    assert log.read_bytes() == before
    from pilotnet.cli import main

    for kind in ("analysed", "video", "monitor", "figures"):
        args = ["export", kind, str(log), "--out", str(log), "--overwrite", "--model", "untrained"]
        assert main(args) == 1
    assert log.read_bytes() == before


def test_a_killed_export_leaves_a_temporary_the_next_export_removes(log, model, tmp_path):
    """A video export killed outright leaves `.name.PID-XXXXXXXX.tmp.mp4`; the next export to the
    same name removes it (killed exports once left 23 MB behind)."""
    out = tmp_path / "v.mp4"
    pid = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    left = tmp_path / f".v.mp4.{int(pid.stdout)}-abcd1234.tmp.mp4"
    left.write_bytes(b"\0" * 1000)
    export.export_video(log, out, model, 0, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap", "v.mp4"]


def test_figures_are_written_to_a_temporary_folder_and_renamed(model, tmp_path, monkeypatch):
    """A figures export failing half-way leaves no folder under the final name (and no
    temporary); a stale temporary folder of a killed export is removed by the next one."""
    from app_helpers import road_frames

    from pilotnet.explain import figures

    frame = road_frames(1)[0]
    folder = tmp_path / "figs"
    calls = []
    real = figures.save_figure

    def fail_third(*a, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise OSError("disk full")
        return real(*a, **kw)

    monkeypatch.setattr(figures, "save_figure", fail_third)
    with pytest.raises(OSError, match="disk full"):
        figures.report_figures(model, frame, folder, Roi(), formats="png", shifts=[0, 10])
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(figures, "save_figure", real)
    pid = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = tmp_path / f".figs.{int(pid.stdout)}-abcd1234.tmp"
    stale.mkdir()
    (stale / "fig3_mask_creation.png").write_bytes(b"half")
    files = figures.report_figures(model, frame, folder, Roi(), formats="png", shifts=[0, 10])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figs"]
    assert sorted(p.name for p in folder.iterdir()) == sorted(p.name for p in files.paths)


def test_cli_export_says_skipped_frames_in_one_line_and_fails_on_an_all_corrupt_log(
    log, tmp_path, capsys
):
    """`pilotnet export analysed`: a skipped corrupt frame is one `warning:` line on stderr; a
    log whose every frame is corrupt is one error line and exit 1, with no output file."""
    from pilotnet.cli import main

    out = tmp_path / "a.mcap"
    assert main(["export", "analysed", str(log), "--out", str(out), "--model", "untrained"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert err == [f"warning: {log}: 1 corrupt frames skipped (3)"]
    bad = write_drive(tmp_path / "bad.mcap", 2, corrupt={0, 1})
    target = tmp_path / "b.mcap"
    assert main(["export", "analysed", str(bad), "--out", str(target), "--model", "untrained"]) == 1
    assert "every frame of 0..1 is corrupt" in capsys.readouterr().err
    assert not target.exists()


def test_the_analysed_log_carries_the_users_bookmarks_at_their_frames(model, tmp_path):
    from app.timeline import write_bookmarks

    log = write_drive(tmp_path / "drive.mcap", 5)
    write_bookmarks(log, [1, 4])
    out = export.export_analysed(log, tmp_path / "a.mcap", model, 0, 4)
    with open_recording(out) as rec:
        assert export.BOOKMARK_TOPIC in rec.topics
        at = [rec.message_at(export.BOOKMARK_TOPIC, i, tolerance_s=0.0) for i in range(5)]
        assert [m and m["frame"] for m in at] == [None, 1, None, None, 4]


def test_a_figure_made_before_the_curves_uses_the_tabs_shifts_and_dilation(model):
    from app_helpers import road_frames

    a = Analyzer(model).analyse(road_frames(1)[0], Roi(), "visualbackprop")
    kwargs = {"shifts": np.array([-6, 0, 6]), "threshold": None, "dilation_px": 7}
    text, _ = export.figure_bytes("shift_csv", "png", model, a, shift_kwargs=kwargs)
    rows = text.decode().strip().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["-6", "0", "6"]
