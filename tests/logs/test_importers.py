"""Importers: Udacity-simulator folders, videos with a steering CSV, image folders, the bundled clips."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap_dialects import jpeg, pattern, png

from pilotnet import RecordingError, open_recording
from pilotnet.logs.importers import (
    describe,
    import_images,
    import_udacity,
    import_video,
    udacity_sessions,
    udacity_timestamp_ns,
)
from pilotnet.logs.vehicle import Vehicle

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
UDACITY = SHARED / "data" / "udacity-sim-track1"
needs_udacity = pytest.mark.skipif(
    not (UDACITY / "driving_log.csv").is_file(),
    reason="../shared/data/udacity-sim-track1 is absent",
)


def expected_inverse_radius(command: float, wheelbase: float = 2.85) -> float:
    """Hand formula: command x 25 deg is the road-wheel angle, positive right; 1/r positive left."""
    return math.tan(-command * math.radians(25)) / wheelbase


@needs_udacity
def test_udacity_sim_folder_from_shared_data(tmp_path):
    """The real simulator log: Windows paths resolved into IMG/, centre JPEG bytes decode to the
    same pixels as the file, side cameras on their own topics, steering as 1/r from the CSV."""
    out = tmp_path / "sim.mcap"
    report = import_udacity(UDACITY, out, limit=25)
    assert report.frames == 25
    rows = [line.split(",") for line in (UDACITY / "driving_log.csv").read_text().splitlines()[:25]]
    with open_recording(out) as rec:
        assert len(rec) == 25 and rec.camera_topic == "/camera/center/image"
        assert set(rec.camera_topics) == {
            "/camera/center/image",
            "/camera/left/image",
            "/camera/right/image",
        }
        for i in (0, 24):
            name = rows[i][0].split("\\")[-1]
            ref = cv2.cvtColor(cv2.imread(str(UDACITY / "IMG" / name)), cv2.COLOR_BGR2RGB)
            np.testing.assert_array_equal(rec[i].image, ref)
            assert rec.timestamps_ns[i] == udacity_timestamp_ns(name)
            assert rec[i].steering == pytest.approx(
                expected_inverse_radius(float(rows[i][3])), abs=1e-12
            )
            left = rows[i][1].split("\\")[-1]
            ref_left = cv2.cvtColor(cv2.imread(str(UDACITY / "IMG" / left)), cv2.COLOR_BGR2RGB)
            np.testing.assert_array_equal(
                rec.image_at("/camera/left/image", i, unchanged=False), ref_left
            )
        assert rec.message_at("/vehicle/controls", 3)["speed_mph"] == pytest.approx(
            float(rows[3][6])
        )
        assert rec.metadata["pilotnet"]["cameras"].count("lateral_offset_m") == 2


def make_udacity_folder(
    root: Path, n: int = 4, header: bool = True, missing: int | None = None
) -> Path:
    """A tiny simulator folder with Windows paths in the CSV, as the recorder writes them."""
    (root / "IMG").mkdir(parents=True)
    lines = ["center,left,right,steering,throttle,brake,speed"] if header else []
    for i in range(n):
        stamp = f"2018_07_16_17_11_{43 + i:02d}_{100 + i:03d}"
        names = [f"{side}_{stamp}.jpg" for side in ("center", "left", "right")]
        for k, nm in enumerate(names):
            if i != missing:
                (root / "IMG" / nm).write_bytes(jpeg(pattern(i + 10 * k)))
        paths = [f"C:\\Users\\me\\Desktop\\track\\IMG\\{nm}" for nm in names]
        lines.append(",".join(paths + [str(0.1 * i - 0.15), "0.5", "0", str(20.0 + i)]))
    (root / "driving_log.csv").write_text("\n".join(lines) + "\n")
    return root


def test_udacity_folder_with_header_and_a_missing_image(tmp_path):
    """A header line is skipped, a row whose centre image is missing is left out and reported,
    times come from the file names, speed becomes m/s."""
    folder = make_udacity_folder(tmp_path / "sim", n=4, missing=2)
    report = import_udacity(folder, tmp_path / "o.mcap")
    assert report.frames == 3 and any("1 rows skipped" in n for n in report.notes)
    with open_recording(tmp_path / "o.mcap") as rec:
        assert len(rec) == 3
        t = rec.timestamps_ns
        assert t[1] - t[0] == 1_001_000_000  # 17:11:43.100 -> 17:11:44.101
        np.testing.assert_allclose(
            rec.steering, [expected_inverse_radius(c) for c in (-0.15, -0.05, 0.15)]
        )
        assert rec.message_at("/vehicle/steering", 0)["speed"] == pytest.approx(20.0 * 0.44704)


def test_udacity_errors_name_the_problem(tmp_path):
    """No CSV, no IMG/, and a CSV line with too few columns: one RecordingError each."""
    with pytest.raises(RecordingError, match="no driving_log.csv"):
        import_udacity(tmp_path, tmp_path / "o.mcap")
    (tmp_path / "driving_log.csv").write_text("a,b\n")
    with pytest.raises(RecordingError, match="no IMG"):
        import_udacity(tmp_path, tmp_path / "o.mcap")
    (tmp_path / "IMG").mkdir()
    with pytest.raises(RecordingError, match="line 1 has 2 columns"):
        import_udacity(tmp_path, tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()


def write_video(path: Path, n: int = 12, fps: float = 10.0) -> None:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (64, 48))
    assert vw.isOpened()
    for i in range(n):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:, : 4 * (i + 1)] = 255  # a white bar that grows: frame order is visible
        vw.write(img)
    vw.release()


def test_video_with_steering_csv(tmp_path):
    """An mp4 plus a CSV of (time_s, road_wheel_angle) at its own rate: frames at i/fps, steering
    interpolated to them through the bicycle model."""
    video = tmp_path / "clip.mp4"
    write_video(video)
    csv = tmp_path / "steer.csv"
    times, angles = [0.0, 0.3, 0.6, 0.9, 1.2], [0.0, 0.03, 0.06, 0.09, 0.12]
    csv.write_text(
        "time_s,road_wheel_angle\n"
        + "".join(f"{t},{a}\n" for t, a in zip(times, angles, strict=True))
    )
    import_video(video, tmp_path / "v.mcap", csv_path=csv)
    with open_recording(tmp_path / "v.mcap") as rec:
        assert len(rec) == 12 and rec.fps == pytest.approx(10.0)
        bar = [int((rec[i].image[24, :, 0] > 128).sum()) for i in range(len(rec))]
        assert bar == sorted(bar) and bar[0] < bar[-1]
        inv_r = np.tan(angles) / Vehicle().wheelbase_m
        exp = np.interp(rec.timestamps_ns / 1e9, times, inv_r)
        np.testing.assert_allclose(rec.steering, exp, atol=1e-12)


def test_video_csv_with_frame_numbers_and_unit(tmp_path):
    """A CSV keyed by frame number with a 'steering' column in steering-wheel degrees."""
    video = tmp_path / "clip.mp4"
    write_video(video, n=5)
    csv = tmp_path / "s.csv"
    csv.write_text("frame,steering\n" + "".join(f"{i},{30 * i}\n" for i in range(5)))
    import_video(video, tmp_path / "v.mcap", csv_path=csv, steering_unit="steering_wheel_deg")
    with open_recording(tmp_path / "v.mcap") as rec:
        v = Vehicle()
        exp = [math.tan(math.radians(30 * i) / v.steering_ratio) / v.wheelbase_m for i in range(5)]
        np.testing.assert_allclose(rec.steering, exp)


def test_video_errors(tmp_path):
    """A missing video, a file that is no video, a CSV without steering column."""
    with pytest.raises(RecordingError, match="no such file"):
        import_video(tmp_path / "none.mp4", tmp_path / "o.mcap")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all")
    with pytest.raises(RecordingError, match="bad.mp4"):
        import_video(bad, tmp_path / "o.mcap")
    video = tmp_path / "clip.mp4"
    write_video(video, n=2)
    csv = tmp_path / "s.csv"
    csv.write_text("time_s,speed\n0,1\n")
    with pytest.raises(RecordingError, match="no steering column"):
        import_video(video, tmp_path / "o.mcap", csv_path=csv)
    assert not (tmp_path / "o.mcap").exists()


def test_image_folder_in_natural_order_with_bytes_kept(tmp_path):
    """frame2 comes before frame10; PNG frames come back exact; a BMP is re-encoded."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in (1, 2, 10):
        (folder / f"frame{i}.png").write_bytes(png(pattern(i)))
    cv2.imwrite(str(folder / "frame11.bmp"), cv2.cvtColor(pattern(11), cv2.COLOR_RGB2BGR))
    (folder / "notes.txt").write_text("not an image")
    report = import_images(folder, tmp_path / "i.mcap", fps=5)
    assert report.frames == 4
    with open_recording(tmp_path / "i.mcap") as rec:
        assert list(rec.timestamps_ns) == [0, 200_000_000, 400_000_000, 600_000_000]
        for k, i in enumerate((1, 2, 10)):
            np.testing.assert_array_equal(rec[k].image, pattern(i))
        assert np.abs(rec[3].image.astype(int) - pattern(11)).mean() < 3


def test_empty_image_folder_is_an_error(tmp_path):
    """A folder without images: a RecordingError naming it."""
    with pytest.raises(RecordingError, match="no image files"):
        import_images(tmp_path, tmp_path / "x.mcap")


@pytest.mark.parametrize(
    "name, frames",
    [
        ("udacity-lanelines-road/solidWhiteRight.mcap", 221),
        ("udacity-vehicle-road/test_video.mcap", 38),
    ],
)
def test_bundled_real_clips_open_with_their_license_next_to_them(name, frames):
    """The shipped MIT road clips: all frames, 640x360 at 25 fps, no steering, license beside them
    and in the metadata, a few MB each."""
    path = REPO / "recordings" / name
    assert (path.parent / "LICENSE").read_text().startswith(("MIT License", "Copyright"))
    assert path.stat().st_size < 6_000_000
    with open_recording(path) as rec:
        assert len(rec) == frames and (rec.width, rec.height) == (640, 360)
        assert rec.fps == pytest.approx(25.0) and rec.steering_topic is None
        assert "Udacity" in rec.metadata["pilotnet"]["license"] and rec.roi is not None


def make_sessions_folder(root: Path, stamps: list[str]) -> Path:
    """A simulator folder whose rows carry the given name stamps (YYYY_MM_DD_hh_mm_ss_mmm)."""
    (root / "IMG").mkdir(parents=True)
    lines = []
    for i, stamp in enumerate(stamps):
        names = [f"{side}_{stamp}.jpg" for side in ("center", "left", "right")]
        for k, nm in enumerate(names):
            (root / "IMG" / nm).write_bytes(jpeg(pattern(i + 10 * k)))
        paths = [f"C:\\Users\\me\\Desktop\\track\\IMG\\{nm}" for nm in names]
        lines.append(",".join(paths + [str(0.01 * i), "0.5", "0", "20"]))
    (root / "driving_log.csv").write_text("\n".join(lines) + "\n")
    return root


def test_udacity_log_of_two_sessions_becomes_two_recordings(tmp_path):
    """A 2024 drive appended before a 2018 one: time runs backwards between them. Each session
    is its own recording with its own times (no 1 ns steps), and the report says so."""
    first = [f"2024_03_01_10_00_00_{ms:03d}" for ms in (0, 100, 200)]
    second = [f"2018_07_16_17_11_{s:02d}_000" for s in (43, 44)]
    folder = make_sessions_folder(tmp_path / "sim", first + second)
    report = import_udacity(folder, tmp_path / "drive.mcap", side_cameras=False)
    paths = [tmp_path / "drive-1.mcap", tmp_path / "drive-2.mcap"]
    assert [r.path for r in [report, *report.more]] == paths
    assert [r.frames for r in [report, *report.more]] == [3, 2]
    assert not (tmp_path / "drive.mcap").exists()
    note = next(n for n in report.notes if "2 sessions" in n)
    assert "drive-1.mcap (2024-03-01 10:00:00, 3 frames)" in note
    assert "drive-2.mcap (2018-07-16 17:11:43, 2 frames)" in note
    lines = list(describe(report))
    assert lines[0].startswith(f"wrote {paths[0]}: 3 frames") and lines[1].startswith(
        f"wrote {paths[1]}: 2 frames"
    )
    with open_recording(paths[0]) as rec:
        assert np.diff(rec.timestamps_ns).tolist() == [100_000_000, 100_000_000]  # 10 fps
        assert rec.timestamps_ns[0] == udacity_timestamp_ns(first[0])
        np.testing.assert_allclose(
            rec.steering, [expected_inverse_radius(c) for c in (0, 0.01, 0.02)]
        )
    with open_recording(paths[1]) as rec:
        assert np.diff(rec.timestamps_ns).tolist() == [1_000_000_000]
        assert rec.timestamps_ns[0] == udacity_timestamp_ns(second[0])
        assert rec.metadata["pilotnet"]["session"] == "2 of 2"


def test_udacity_sessions_split_where_time_goes_back_or_stops_long():
    """Backwards steps and gaps over UDACITY_SESSION_GAP_S open a session; ties and short gaps not."""
    s = 1_000_000_000
    times = [0, s, s, 2 * s, 1, 2, 2 + 3600 * s, 2 + 3601 * s]
    assert [list(r) for r in udacity_sessions(times)] == [[0, 1, 2, 3], [4, 5], [6, 7]]
    assert [list(r) for r in udacity_sessions([0, s, 2 * s])] == [[0, 1, 2]]


def test_udacity_sessions_refuse_to_replace_any_part_before_writing(tmp_path):
    """The second session's file exists: nothing is written (no half-imported log)."""
    folder = make_sessions_folder(
        tmp_path / "sim", ["2024_03_01_10_00_00_000", "2018_07_16_17_11_43_000"]
    )
    (tmp_path / "drive-2.mcap").write_bytes(b"mine")
    with pytest.raises(RecordingError, match="drive-2.mcap: already exists"):
        import_udacity(folder, tmp_path / "drive.mcap")
    assert not (tmp_path / "drive-1.mcap").exists()
    assert (tmp_path / "drive-2.mcap").read_bytes() == b"mine"


def test_udacity_row_with_a_non_numeric_steering_is_one_error(tmp_path):
    folder = make_udacity_folder(tmp_path / "sim", n=2, header=False)
    csv_path = folder / "driving_log.csv"
    csv_path.write_text(csv_path.read_text().replace(",-0.15,", ",left,"))
    with pytest.raises(RecordingError, match="line 1 is not numeric"):
        import_udacity(folder, tmp_path / "o.mcap")
