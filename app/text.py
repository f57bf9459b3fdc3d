"""Strings from files and logs (names, topics, metadata, messages) made safe for viser's markdown
and HTML, which the browser renders unsanitised: a recording named `<img onerror=...>.mcap`
must show as its name, not run."""

from __future__ import annotations

import html
import re

# Every character markdown gives a meaning to (CommonMark lets any ASCII punctuation be escaped);
# `<`, `>` and `&` are left to html.escape, whose entities markdown shows as the characters.
_MARKDOWN_ACTIVE = re.compile(r"([\\`*_{}\[\]()#+\-.!|~:/])")


def html_text(s: object) -> str:
    """`s` as text inside an HTML element or attribute."""
    return html.escape(str(s), quote=True)


def md_text(s: object) -> str:
    """`s` as text inside viser markdown: one line, no markup, no HTML."""
    one_line = " ".join(str(s).splitlines())
    return html.escape(_MARKDOWN_ACTIVE.sub(r"\\\1", one_line), quote=False)
