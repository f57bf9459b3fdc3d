"""Atomic writes: ordinary permissions for finished files, and nothing changed after a failure."""

from __future__ import annotations

import os
import stat

import pytest

from pilotnet.atomic import write_atomically
from pilotnet.commands.evaluate import write_text


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_a_finished_file_has_the_permissions_of_any_new_file(tmp_path):
    """Under umask 022 a result is 0644 like `open(..., 'w')` makes it, not mkstemp's 0600."""
    old = os.umask(0o022)
    try:
        out = write_atomically(tmp_path / "r.json", lambda tmp: tmp.write_text("{}"))
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
    finally:
        os.umask(old)
    assert out.read_text() == "{}"
    assert mode(out) == mode(plain) == 0o644


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "results.md"
    target.write_text("the user's results")

    def fail(tmp):
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(target, fail)
    assert target.read_text() == "the user's results"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.md"]


def test_evaluate_results_are_readable_by_others(tmp_path):
    """`pilotnet evaluate --json/--markdown` files were 0600 before they went through this."""
    old = os.umask(0o022)
    try:
        write_text(tmp_path / "e.md", "| a |", overwrite=False)
    finally:
        os.umask(old)
    assert mode(tmp_path / "e.md") == 0o644
