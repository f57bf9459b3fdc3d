"""The GUI's static files travel inside viser's messages: the snippets must carry them unchanged."""

from __future__ import annotations

from html.parser import HTMLParser

from app import assets


class _Attrs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def test_a_script_snippet_runs_the_file_unchanged_from_an_image_that_cannot_load():
    """viser inserts HTML as innerHTML, where <script> never runs; an <img> error handler does."""
    snippet = assets.script_html("slider_keys.js")
    parser = _Attrs()
    parser.feed(snippet)
    assert [t for t, _ in parser.tags] == ["img"]
    attrs = parser.tags[0][1]
    assert attrs["src"] == "data:,"  # an empty resource: never a valid image, so onerror fires
    assert attrs["onerror"] == assets.read_text("slider_keys.js")  # quotes and < survive


def test_the_stylesheet_snippet_is_one_style_element():
    snippet = assets.style_html()
    assert snippet.startswith("<style>") and snippet.endswith("</style>")
    assert assets.read_text("style.css") in snippet
