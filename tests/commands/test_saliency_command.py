"""Specification of `pilotnet saliency IMAGE`: figures from a real JPEG, one-line errors, no clobbering."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest

import pilotnet.explain.figures
import pilotnet.model.checkpoint
from pilotnet.cli import main
from pilotnet.explain.saliency import METHODS

DEMO = Path(__file__).resolve().parents[2] / "static" / "demo_road.jpg"


@pytest.fixture
def small_jpeg(tmp_path) -> Path:
    """The bundled road photo at 320x180, written by OpenCV as a real JPEG."""
    img = cv2.resize(cv2.imread(str(DEMO)), (320, 180), interpolation=cv2.INTER_AREA)
    path = tmp_path / "road.jpg"
    assert cv2.imwrite(str(path), img)
    return path


@pytest.fixture(autouse=True)
def quick_figures(monkeypatch):
    """Draft resolution: these tests are about the command line; test_figures covers the figures."""
    monkeypatch.setattr(pilotnet.explain.figures, "DPI", 40)


def run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_untrained_model_writes_all_figures(tmp_path, small_jpeg, capsys):
    """--model untrained: the four figures and the CSV, and a summary naming the folder."""
    out_dir = tmp_path / "figs"
    code, out, err = run(
        [
            "saliency",
            str(small_jpeg),
            "--model",
            "untrained",
            "--out",
            str(out_dir),
            "--format",
            "png",
            "--max-shift",
            "8",
            "--step",
            "4",
        ],
        capsys,
    )
    assert code == 0, err
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == [
        "fig3_mask_creation.png",
        "fig4_salient_objects.png",
        "fig7_roi_panels.png",
        "fig8_steering_vs_shift.csv",
        "fig8_steering_vs_shift.png",
    ]
    assert f"wrote 5 files to {out_dir}" in out
    assert "Class 1 slope" in out
    csv_rows = (out_dir / "fig8_steering_vs_shift.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + 5  # header and shifts -8, -4, 0, 4, 8


def test_existing_outputs_need_overwrite_and_roi_in_pixels(tmp_path, small_jpeg, capsys):
    """An existing figure is refused, naming it, and kept; --overwrite replaces it. (--roi in pixels.)"""
    mine = tmp_path / "fig3_mask_creation.png"
    mine.write_bytes(b"mine")
    argv = [
        "saliency",
        str(small_jpeg),
        "--model",
        "untrained",
        "--out",
        str(tmp_path),
        "--format",
        "png",
        "--max-shift",
        "0",
        "--roi",
        "0,80,320,96",
    ]
    code, _, err = run(argv, capsys)
    assert code == 1
    assert err.strip().splitlines() == [
        f"pilotnet saliency: error: {mine}: already exists; pass overwrite (--overwrite) to replace it"
    ]
    assert mine.read_bytes() == b"mine" and len(list(tmp_path.iterdir())) == 2  # + the JPEG
    code, out, err = run([*argv, "--overwrite"], capsys)
    assert code == 0, err
    assert mine.read_bytes().startswith(b"\x89PNG")
    # printed as --roi takes it (left,top,width,height pixels): the --roi given, back
    assert "ROI 0,80,320,96 px (left,top,width,height" in out


def test_without_a_shipped_model_the_error_is_load_models(
    tmp_path, small_jpeg, capsys, monkeypatch
):
    """No --model and no shipped weights: the one-line CheckpointError from load_model, exit 1."""
    monkeypatch.setattr(
        pilotnet.model.checkpoint, "SHIPPED_MODEL", tmp_path / "weights" / "pilotnet.pt"
    )
    code, _, err = run(["saliency", str(small_jpeg), "--out", str(tmp_path / "o")], capsys)
    assert code == 1
    assert err.strip().splitlines() == [
        f"pilotnet saliency: error: {tmp_path / 'weights' / 'pilotnet.pt'}: the shipped model is "
        "missing; build it with `pilotnet train --ship` or pass --model FILE"
    ]
    assert not (tmp_path / "o").exists()


def test_bad_inputs_are_one_line_errors_naming_the_file(tmp_path, small_jpeg, capsys):
    """A file that is not an image, a missing file, a bad ROI and a bad format."""
    fake = tmp_path / "notes.jpg"
    fake.write_text("not a picture")
    for argv, needle in [
        (["saliency", str(fake), "--model", "untrained"], f"{fake}: not an image"),
        (
            ["saliency", str(tmp_path / "nope.png"), "--model", "untrained"],
            "nope.png: no such image",
        ),
        (["saliency", str(small_jpeg), "--model", "untrained", "--roi", "1,2"], "--roi 1,2"),
        (["saliency", str(small_jpeg), "--model", str(fake)], f"{fake}: not a PilotNet checkpoint"),
    ]:
        code, _, err = run(argv, capsys)
        assert code == 1, argv
        assert len(err.strip().splitlines()) == 1 and needle in err, err
    # Values the argument types refuse are usage errors: one line too, exit 2, before any work.
    for argv, needle in [
        (["saliency", str(small_jpeg), "--model", "untrained", "--format", "gif"], "--format"),
        (
            ["saliency", str(small_jpeg), "--model", "untrained", "--class1-share", "1.5"],
            "--class1",
        ),
    ]:
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        err = capsys.readouterr().err
        assert exit_.value.code == 2, argv
        assert len(err.strip().splitlines()) == 1 and needle in err, err


def test_help_explains_untrained(capsys):
    """`pilotnet saliency --help` documents --model untrained."""
    with pytest.raises(SystemExit) as exit_:
        main(["saliency", "--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "'untrained' = a randomly initialised PilotNet (seed 0) with the default ROI" in text


def test_compare_prints_every_methods_score(tmp_path, small_jpeg, capsys):
    """--compare adds a fidelity table with one row per saliency method."""
    code, out, err = run(
        [
            "saliency",
            str(small_jpeg),
            "--model",
            "untrained",
            "--out",
            str(tmp_path),
            "--format",
            "png",
            "--max-shift",
            "4",
            "--step",
            "4",
            "--compare",
        ],
        capsys,
    )
    assert code == 0, err
    table = out[out.index("fidelity by method") :].splitlines()[2:6]
    assert [row.split()[0] for row in table] == list(METHODS)


def test_every_command_offers_the_registrys_methods_and_refuses_others(tmp_path, capsys):
    """saliency --method, export --method and evaluate --methods: the help lists the registry's
    methods; an unknown one is refused in one line naming it, before any model is loaded."""
    from pilotnet.explain.methods import REGISTRY

    names = list(REGISTRY)
    for command in (["saliency", "image.jpg"], ["export", "monitor", "log.mcap"], ["evaluate"]):
        with pytest.raises(SystemExit):
            main([command[0], "--help"])
        help_text = " ".join(capsys.readouterr().out.split())
        assert all(n in help_text for n in names), command[0]
    with pytest.raises(SystemExit) as exit_:
        main(["saliency", "image.jpg", "--method", "lrp"])
    assert exit_.value.code == 2 and "invalid choice: 'lrp'" in capsys.readouterr().err
    for argv, needle in [
        (["export", "monitor", str(tmp_path / "log.mcap"), "--method", "lrp"], "--method must"),
        (["evaluate", "--closed-loop", "--methods", "gradient,lrp"], "--methods: each method"),
    ]:
        code, _, err = run(argv, capsys)
        assert code == 1, argv
        lines = err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "'lrp'" in lines[0], err
        assert ", ".join(names) in lines[0]


@pytest.mark.parametrize(
    "extra,max_shift,dilation",
    [
        ([], 64, 48),  # the defaults: 0.2 and 0.15 of the 320-pixel-wide ROI
        (["--max-shift", "8", "--step", "4", "--dilation", "30"], 8, 30),  # frame pixels, as given
        (["--max-shift", "5%", "--dilation", "10%"], 16, 32),  # percentages of the ROI width
    ],
)
def test_shift_sizes_follow_the_roi_width_unless_given_in_pixels(
    tmp_path, small_jpeg, capsys, extra, max_shift, dilation
):
    """A 320-wide image with the default (full-width) ROI: the summary names the sizes used, and
    the Figure 8 CSV holds the shifts from -max to +max."""
    code, out, err = run(
        ["saliency", str(small_jpeg), "--model", "untrained", "--out", str(tmp_path / "f")]
        + ["--format", "png", *extra],
        capsys,
    )
    assert code == 0, err
    assert f"shifts of up to {max_shift} px" in out and f"dilation {dilation} px" in out
    rows = (tmp_path / "f" / "fig8_steering_vs_shift.csv").read_text().splitlines()[1:]
    shifts = [int(float(r.split(",")[0])) for r in rows]
    assert shifts[0] == -max_shift and shifts[-1] == max_shift


def test_a_percentage_that_comes_to_too_many_pixels_is_one_line(tmp_path, capsys):
    """--dilation 100% of a 320-wide ROI is 320 px, over the 200 px bound: refused in one line."""
    img = tmp_path / "wide.png"
    assert cv2.imwrite(str(img), cv2.resize(cv2.imread(str(DEMO)), (320, 60)))
    code, out, err = run(
        ["saliency", str(img), "--model", "untrained", "--out", str(tmp_path / "f")]
        + ["--dilation", "100%"],
        capsys,
    )
    assert code != 0 and "--dilation 100%: 320 frame pixels" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "f").exists()
