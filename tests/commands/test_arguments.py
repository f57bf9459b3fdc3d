"""Specification of the command line's numbers and outputs: bad values are one line, at once.

Every subcommand of sim, train, saliency and import refuses a non-finite, negative or absurd
number before it does any work (`sim record --seconds 1e12` used to run for ever), an output that
is a folder, sits under a file or names an input, with one line on stderr and a non-zero exit.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import cv2
import pytest

from pilotnet.cli import main
from pilotnet.commands import sim as sim_cmd
from pilotnet.sim import record as sim_record

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "static" / "demo_road.jpg"
DRIVE = REPO / "recordings" / "roadworld" / "grass-edge.mcap"


@pytest.fixture
def jpeg(tmp_path) -> Path:
    img = cv2.resize(cv2.imread(str(DEMO)), (320, 180), interpolation=cv2.INTER_AREA)
    path = tmp_path / "road.jpg"
    assert cv2.imwrite(str(path), img)
    return path


def one_line_refusal(argv: list[str], capsys, needle: str, code: int | None = None) -> str:
    """Run argv; it must exit non-zero within seconds with one stderr line containing needle."""
    t0 = time.monotonic()
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    err = capsys.readouterr().err
    assert time.monotonic() - t0 < 20, argv
    assert rc not in (0, None), (argv, err)
    if code is not None:
        assert rc == code, (argv, rc, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], (argv, err)
    assert "Traceback" not in err
    return lines[0]


BAD_NUMBERS = [
    (
        ["sim", "record", "--scenario", "grass-edge", "--out", "{t}/a.mcap", "--seconds", v],
        "--seconds",
    )
    for v in ("1e12", "inf", "nan", "-1", "0", "lots")
] + [
    (["sim", "record", "--scenario", "grass-edge", "--out", "{t}/a.mcap", "--fps", "1e9"], "--fps"),
    (
        [
            "sim",
            "record",
            "--scenario",
            "grass-edge",
            "--out",
            "{t}/a.mcap",
            "--jpeg-quality",
            "900",
        ],
        "--jpeg-quality",
    ),
    (
        ["sim", "record", "--scenario", "grass-edge", "--out", "{t}/a.mcap", "--seed", "-3"],
        "--seed",
    ),
    (["sim", "frame", "--scenario", "grass-edge", "--out", "{t}/f.png", "--s", "1e15"], "--s"),
    (["sim", "frame", "--scenario", "grass-edge", "--out", "{t}/f.png", "--yaw", "nan"], "--yaw"),
    (["train", "x.mcap", "--steps", "-5"], "--steps"),
    (["train", "x.mcap", "--steps", "1e30"], "--steps"),
    (["train", "x.mcap", "--batch-size", "0"], "--batch-size"),
    (["train", "x.mcap", "--lr", "inf"], "--lr"),
    (["train", "x.mcap", "--val-fraction", "1.5"], "--val-fraction"),
    (["train", "x.mcap", "--segment-s", "-2"], "--segment-s"),
    (["train", "x.mcap", "--augment", "100000"], "--augment"),
    (["train", "x.mcap", "--fps", "0"], "--fps"),
    (["train", "x.mcap", "--max-yaw-deg", "nan"], "--max-yaw-deg"),
    (["train", "x.mcap", "--activation-l1", "-0.1"], "--activation-l1"),
    (["saliency", "{jpeg}", "--model", "untrained", "--format", "png,exe"], "--format"),
    (["saliency", "{jpeg}", "--model", "untrained", "--formats", "png,exe"], "png, svg, pdf"),
    (["saliency", "{jpeg}", "--model", "untrained", "--dilation", "3000"], "--dilation"),
    (["saliency", "{jpeg}", "--model", "untrained", "--max-shift", "100000"], "--max-shift"),
    (["saliency", "{jpeg}", "--model", "untrained", "--step", "0"], "--step"),
    (["saliency", "{jpeg}", "--model", "untrained", "--dilation", "150%"], "--dilation"),
    (["saliency", "{jpeg}", "--model", "untrained", "--dilation", "-1%"], "--dilation"),
    (["saliency", "{jpeg}", "--model", "untrained", "--dilation", "wide"], "--dilation"),
    (["saliency", "{jpeg}", "--model", "untrained", "--max-shift", "nan%"], "--max-shift"),
    (["evaluate", "x.mcap", "--dilation", "2.5"], "--dilation"),
    (["evaluate", "x.mcap", "--trust-frames", "-1"], "--trust-frames"),
    (["evaluate", "x.mcap", "--deletion-steps", "1"], "--deletion-steps"),
    (["saliency", "{jpeg}", "--model", "untrained", "--class1-share", "nan"], "--class1-share"),
    (["import", "udacity", "{t}", "--limit", "-1"], "--limit"),
    (["import", "video", "v.mp4", "--fps", "inf"], "--fps"),
    (["import", "video", "v.mp4", "--quality", "101"], "--quality"),
    (["import", "video", "v.mp4", "--max-width", "0"], "--max-width"),
    (["import", "images", "{t}", "--fps", "-10"], "--fps"),
]


@pytest.mark.parametrize(
    "argv,needle", BAD_NUMBERS, ids=lambda v: " ".join(v) if isinstance(v, list) else v
)
def test_a_bad_number_is_refused_at_once_in_one_line(argv, needle, tmp_path, jpeg, capsys):
    argv = [a.format(t=tmp_path, jpeg=jpeg) for a in argv]
    line = one_line_refusal(argv, capsys, needle, code=2)
    assert line.startswith("pilotnet ")
    assert not (tmp_path / "a.mcap").exists() and not (tmp_path / "f.png").exists()


def test_the_sim_commands_bounds_are_the_recorders():
    """`pilotnet --help` does not import the renderer, so the bound is written twice: they agree."""
    assert sim_cmd.MAX_SECONDS == sim_record.MAX_SECONDS
    assert sim_cmd.MAX_FPS == sim_record.MAX_FPS


def test_the_recorder_itself_refuses_an_unbounded_drive(tmp_path):
    """Called from Python, record() refuses what the command line would: no hang, no file."""
    from pilotnet.errors import PilotNetError

    for seconds, fps in ((1e12, 20.0), (float("nan"), 20.0), (10.0, float("inf"))):
        with pytest.raises(PilotNetError, match="seconds must be in"):
            sim_record.record("grass-edge", seconds, 0, tmp_path / "a.mcap", fps=fps)
    assert not (tmp_path / "a.mcap").exists()


def test_an_output_that_is_a_folder_is_refused_and_kept(tmp_path, jpeg, capsys):
    """--out DIR --overwrite: one line, exit 1, the folder and what is in it untouched."""
    d = tmp_path / "d"
    d.mkdir()
    (d / "keep.txt").write_text("mine")
    for argv in (
        [
            "sim",
            "record",
            "--scenario",
            "grass-edge",
            "--seconds",
            "1",
            "--out",
            str(d),
            "--overwrite",
        ],
        ["sim", "frame", "--scenario", "grass-edge", "--out", str(d), "--overwrite"],
        ["import", "images", str(tmp_path / "imgs"), "-o", str(d), "--overwrite"],
    ):
        (tmp_path / "imgs").mkdir(exist_ok=True)
        shutil.copy(jpeg, tmp_path / "imgs" / "a.jpg")
        one_line_refusal(argv, capsys, f"{d}: --out is a folder", code=1)
    assert (d / "keep.txt").read_text() == "mine" and len(list(d.iterdir())) == 1


def test_an_output_under_a_file_or_in_a_missing_folder_is_one_line(tmp_path, jpeg, capsys):
    """A file where the output's folder should be: one line naming it, for every command."""
    f = tmp_path / "file"
    f.write_text("mine")
    cases = [
        ["sim", "record", "--scenario", "grass-edge", "--seconds", "1", "--out", f"{f}/a.mcap"],
        ["saliency", str(jpeg), "--model", "untrained", "--format", "png", "--out", str(f)],
        ["saliency", str(jpeg), "--model", "untrained", "--format", "png", "--out", f"{f}/sub"],
        ["train", str(DRIVE), "--steps", "1", "--out", str(f)],
        ["train", "--ship", "--out", str(f)],
        ["import", "images", str(tmp_path), "-o", f"{f}/x.mcap"],
    ]
    for argv in cases:
        one_line_refusal(argv, capsys, str(f), code=1)
    assert f.read_text() == "mine"


def test_an_output_never_replaces_an_input(tmp_path, jpeg, capsys):
    """import with --out naming its own input and --overwrite: refused, the input unchanged."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    src = folder / "a.jpg"
    shutil.copy(jpeg, src)
    before = src.read_bytes()
    one_line_refusal(
        ["import", "images", str(folder), "-o", str(src), "--overwrite"],
        capsys,
        "names an input",
        code=1,
    )
    assert src.read_bytes() == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_output_folder_is_one_line(tmp_path, jpeg, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for argv in (
            [
                "sim",
                "record",
                "--scenario",
                "grass-edge",
                "--seconds",
                "1",
                "--out",
                f"{ro}/a.mcap",
            ],
            ["saliency", str(jpeg), "--model", "untrained", "--format", "png", "--out", f"{ro}/s"],
        ):
            one_line_refusal(argv, capsys, "not writable", code=1)
    finally:
        ro.chmod(0o755)


def test_an_os_error_while_writing_is_one_line(tmp_path, jpeg, capsys, monkeypatch):
    """A folder that turns read-only (or a full disk) mid-write: the CLI prints the file and the
    reason, no traceback, exit 1 (root ignores permissions, so the failure is injected)."""
    import pilotnet.atomic

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / "s" / "x.png"))

    monkeypatch.setattr(pilotnet.atomic.os, "replace", refuse)
    line = one_line_refusal(
        [
            "saliency",
            str(jpeg),
            "--model",
            "untrained",
            "--format",
            "png",
            "--out",
            str(tmp_path / "s"),
            "--max-shift",
            "0",
        ],
        capsys,
        "Permission denied",
        code=1,
    )
    assert line == f"pilotnet saliency: error: {tmp_path / 's' / 'x.png'}: Permission denied"


def test_saliency_prints_the_roi_as_roi_takes_it(jpeg, tmp_path, capsys):
    """The printed ROI, given back as --roi, is the same ROI (left,top,width,height pixels)."""
    assert (
        main(
            [
                "saliency",
                str(jpeg),
                "--model",
                "untrained",
                "--format",
                "png",
                "--max-shift",
                "0",
                "--out",
                str(tmp_path / "a"),
                "--roi",
                "10,60,300,100",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "ROI 10,60,300,100 px (left,top,width,height" in out
    assert (
        main(
            [
                "saliency",
                str(jpeg),
                "--model",
                "untrained",
                "--format",
                "png",
                "--max-shift",
                "0",
                "--out",
                str(tmp_path / "b"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    printed = out.split("ROI ")[1].split(" px")[0]
    assert (
        main(
            [
                "saliency",
                str(jpeg),
                "--model",
                "untrained",
                "--format",
                "png",
                "--max-shift",
                "0",
                "--out",
                str(tmp_path / "c"),
                "--roi",
                printed,
            ]
        )
        == 0
    )
    assert f"ROI {printed} px" in capsys.readouterr().out


def test_the_argument_types_accept_their_range_and_nothing_else():
    """The shared types: ends included or not as stated, every non-finite value refused."""
    import argparse

    from pilotnet.commands import args

    pos = args.positive_float(10.0)
    assert pos("10") == 10.0 and pos("1e-9") == 1e-9
    frac = args.fraction
    assert frac("0.5") == 0.5
    count = args.int_range(1, 5)
    assert count("5") == 5 and args.seed("4294967295") == 2**32 - 1
    assert args.figure_formats("PNG, .svg,png") == ["png", "svg"]
    for parse, bad in [
        (pos, "0"),
        (pos, "10.0001"),
        (pos, "-inf"),
        (pos, "NaN"),
        (args.nonnegative_float(1.0), "-0.0001"),
        (args.signed_float(2.0), "-2.5"),
        (frac, "0"),
        (frac, "1"),
        (count, "0"),
        (count, "2.5"),
        (args.seed, "4294967296"),
        (args.figure_formats, "png,exe"),
        (args.figure_formats, ""),
    ]:
        with pytest.raises(argparse.ArgumentTypeError):
            parse(bad)
    with pytest.raises(argparse.ArgumentTypeError, match=r"expected a value in \[0, 4294967295\]"):
        args.seed("-1")
