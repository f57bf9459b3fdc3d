"""Which recordings the server lists, what it says about them, and the ROI sidecar files."""

from __future__ import annotations

import hashlib

import pytest
from app_helpers import write_drive

from app.catalog import (
    build_catalog,
    find_recordings,
    read_sidecar_roi,
    sidecar_path,
    write_sidecar_roi,
)
from pilotnet.errors import RecordingError
from pilotnet.model.roi import Roi


def test_folders_are_searched_files_taken_as_given_hidden_files_skipped(tmp_path):
    (tmp_path / "sub").mkdir()
    a = write_drive(tmp_path / "a.mcap", 2)
    b = write_drive(tmp_path / "sub" / "b.mcap", 2)
    (tmp_path / ".a.mcap.tmp.mcap").write_bytes(b"partial")  # a writer's temporary file
    (tmp_path / "notes.txt").write_text("not a log")
    other = tmp_path.parent / f"{tmp_path.name}_x.mcap"
    other.write_bytes(b"x")
    found = find_recordings([tmp_path, other, a])
    assert found == [a.resolve(), b.resolve(), other.resolve()], (
        "sorted, deduplicated, given file last"
    )


def test_catalog_describes_each_log_and_marks_unreadable_ones(tmp_path):
    write_drive(tmp_path / "good.mcap", 5, roi=Roi(0, 0.4, 1, 0.5))
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap")
    good, junk = build_catalog([tmp_path])
    assert (good.name, good.frames, good.has_steering, good.error) == ("good.mcap", 5, True, None)
    assert good.duration_s == pytest.approx(0.16)  # 5 frames at 25 fps
    assert good.log_roi == Roi(0, 0.4, 1, 0.5)
    assert junk.error and "junk.mcap" in junk.error and junk.label() == "junk.mcap (unreadable)"


def test_same_names_in_two_folders_get_their_folder(tmp_path):
    for d in ("day1", "day2"):
        (tmp_path / d).mkdir()
        write_drive(tmp_path / d / "drive.mcap", 1)
    assert [i.name for i in build_catalog([tmp_path])] == ["day1/drive.mcap", "day2/drive.mcap"]


def test_roi_sidecar_round_trip_leaves_the_log_untouched(tmp_path):
    log = write_drive(tmp_path / "d.mcap", 2)
    digest = hashlib.sha256(log.read_bytes()).hexdigest()
    assert read_sidecar_roi(log) is None
    side = write_sidecar_roi(log, Roi(0.05, 0.5, 0.9, 0.4))
    assert side == sidecar_path(log) == tmp_path / "d.mcap.roi.json"
    assert read_sidecar_roi(log) == Roi(0.05, 0.5, 0.9, 0.4)
    assert hashlib.sha256(log.read_bytes()).hexdigest() == digest
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.mcap", "d.mcap.roi.json"], (
        "no temp left"
    )


def test_a_broken_sidecar_is_a_one_line_error_naming_it(tmp_path):
    log = write_drive(tmp_path / "d.mcap", 1)
    sidecar_path(log).write_text("{oops")
    with pytest.raises(RecordingError, match=r"d\.mcap\.roi\.json: not a ROI sidecar"):
        read_sidecar_roi(log)
