"""`pilotnet info` and `pilotnet import` on the command line: the report, JSON, and one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys

from mcap_dialects import pattern, png, write_ros1, write_ros2

from pilotnet.cli import main


def test_info_prints_frames_topics_size_duration_rate_and_assumptions(tmp_path, capsys):
    """A ROS 2 log with Ackermann steering: the text report has every field the issue lists and
    says which vehicle was assumed."""
    p = tmp_path / "r.mcap"
    write_ros2(p, n=10)
    assert main(["info", str(p)]) == 0
    out = capsys.readouterr().out
    for text in (
        "frames           10",
        "camera topic     /camera/front/image_raw/compressed",
        "steering topic   /ackermann_cmd",
        "width            32",
        "height           24",
        "duration_s       0.450",
        "frame rate       20.000 fps",
        "1/m (inverse turning radius, positive left)",
        "road-wheel angle (rad)",
        "vehicle not in the log",
    ):
        assert text in out, text


def test_info_json_is_one_object_with_the_same_numbers(tmp_path, capsys):
    """--json prints a parseable object: frames, topics, width, height, duration, rate, steering."""
    p = tmp_path / "r1.mcap"
    write_ros1(p, n=7)
    assert main(["info", str(p), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 7 and info["camera_topic"] == "/center_camera/image_color"
    assert info["steering_topic"] == "/vehicle/steering_report"
    assert (info["width"], info["height"], info["fps"]) == (32, 24, 20.0)
    assert info["duration_s"] == 0.3
    assert "steering-wheel angle" in info["steering_source"]
    assert info["topics"]["/vehicle/steering_report"]["schema"] == "dbw_mkz_msgs/SteeringReport"


def test_bad_file_gives_one_line_on_stderr_and_exit_code_1_without_traceback(tmp_path):
    """A garbage file, run as a real process: exit 1, one stderr line naming the file."""
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(b"\x00" * 64)
    r = subprocess.run(
        [sys.executable, "-m", "pilotnet", "info", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_import_images_then_info_and_no_overwrite(tmp_path, capsys):
    """`pilotnet import images` writes a log that `info` reads; a second import to the same file
    fails with one line unless --overwrite."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(3):
        (folder / f"{i}.png").write_bytes(png(pattern(i)))
    out = tmp_path / "imgs.mcap"
    assert main(["import", "images", str(folder), "-o", str(out), "--fps", "4"]) == 0
    assert "3 frames" in capsys.readouterr().out
    assert main(["info", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["fps"] == 4.0
    assert main(["import", "images", str(folder), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert "already exists" in err and str(out) in err and len(err.strip().splitlines()) == 1
    assert main(["import", "images", str(folder), "-o", str(out), "--overwrite"]) == 0


def test_the_command_line_is_built_without_loading_torch():
    """`pilotnet --help` and `pilotnet info` start in well under a second: building the parser of
    every subcommand imports no torch (it took about 2 s of start-up before)."""
    code = (
        "import sys; from pilotnet.cli import build_parser; build_parser(); "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_image_and_chunk_limits_are_flags_and_a_refusal_names_the_frame(tmp_path, capsys):
    """`--max-image-mp` below the log's 32x24 frames: one line naming the frame and the limit,
    exit 1; the default reads it; a limit that is not positive is one line too."""
    p = tmp_path / "r.mcap"
    write_ros2(p, n=3)
    assert main(["info", str(p), "--max-image-mp", "0.0001"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "r.mcap" in err and "frame 0" in err and "32x24" in err and "--max-image-mp" in err
    assert main(["info", str(p), "--max-chunk-mb", "64", "--max-image-mp", "100"]) == 0
    capsys.readouterr()
    assert main(["info", str(p), "--max-chunk-mb", "0"]) == 1
    assert "must be positive" in capsys.readouterr().err


def test_info_reports_damage_as_warnings(tmp_path, capsys):
    """A log cut short: info still describes what is there, with the warning in its report."""
    p = tmp_path / "r.mcap"
    write_ros2(p, n=60, chunk_size=3000)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    assert main(["info", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "warning" in out and "truncated" in out
