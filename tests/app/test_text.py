"""Names from files reach viser's markdown and HTML as text: markup in them is shown, not applied."""

from __future__ import annotations

import html

from app.catalog import RecordingInfo
from app.text import html_text, md_text
from app.widgets import recordings_table

NAME = "<img src=x onerror=alert(1)>*bold*_it_[a](b)`c`#|~&amp;\\.mcap"


def test_a_name_in_html_is_escaped_and_reads_back_as_itself():
    out = html_text(NAME)
    assert "<" not in out and ">" not in out and html.unescape(out) == NAME


def test_a_name_in_markdown_has_every_active_character_escaped():
    out = md_text(NAME + "\n# heading")
    assert "<" not in out and "\n" not in out
    for part in (r"\*bold\*", r"\_it\_", r"\[a\]\(b\)", r"\`c\`", r"\#\|\~", r"\\\."):
        assert part in out, f"{part!r} not in {out!r}"
    assert "&amp;amp;" in out  # the name's own "&amp;" shows as those five characters


def test_the_recordings_table_escapes_names_from_the_files(tmp_path):
    info = RecordingInfo(path=tmp_path / NAME, name=NAME, frames=3, duration_s=0.1)
    table = recordings_table([info])
    assert "<img" not in table and html_text(NAME) in table
