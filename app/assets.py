"""The GUI's own static files (styles, icons, help text), embedded in the page as data URLs.

viser serves its client from the wheel and has no hook for a folder of our own, so everything the
GUI shows beyond viser's widgets travels inside the messages: CSS in a <style> element, images as
`data:` URLs, the help as markdown.
"""

from __future__ import annotations

import base64
import html
import mimetypes
from functools import lru_cache
from pathlib import Path

from pilotnet.resources import package_path

STATIC = package_path("app.static")  # static/ in the repository


def static_path(name: str) -> Path:
    return STATIC / name


@lru_cache(maxsize=32)
def read_text(name: str) -> str:
    return static_path(name).read_text(encoding="utf-8")


@lru_cache(maxsize=32)
def data_url(name: str) -> str:
    """`data:<mime>;base64,...` for a file in static/."""
    mime = mimetypes.guess_type(name)[0] or "application/octet-stream"
    payload = base64.b64encode(static_path(name).read_bytes()).decode("ascii")
    return f"data:{mime};base64,{payload}"


def style_html() -> str:
    """The stylesheet as an HTML snippet for `gui.add_html`."""
    return f"<style>{read_text('style.css')}</style>"


def script_html(name: str) -> str:
    """A script in static/ as an HTML snippet for `gui.add_html`.

    viser inserts the snippet as innerHTML, where a <script> element never runs; the error handler
    of an image that cannot load does, once, when the snippet is first shown.
    """
    return inline_script_html(read_text(name))


def inline_script_html(source: str) -> str:
    """JavaScript source as an HTML snippet that runs once, as `script_html` does."""
    code = html.escape(source, quote=True)
    return f'<img src="data:," alt="" style="display:none" onerror="{code}"/>'


def help_html() -> str:
    """The help text (markdown in static/help.md) wrapped in the styled container."""
    return read_text("help.md")


# The logo, kept in code (static/ holds no copy): its text is given a length (textLength)
# inside the view box, so no font on the client can run it past the edge and clip it.
LOGO_SVG = (
    '<svg xmlns="http://www.w3.org/2000/svg" width="180" height="32" viewBox="0 0 180 32">'
    '<rect x="1" y="4" width="34" height="24" rx="3" fill="#1e2126" stroke="#00ff00"'
    ' stroke-width="2"/>'
    '<path d="M8 26 L16 12 L20 12 L28 26" fill="none" stroke="#ffffff" stroke-width="2"/>'
    '<path d="M18 26 C18 20 20 16 24 12" fill="none" stroke="#ffaa00" stroke-width="2"/>'
    '<text x="42" y="22" textLength="130" lengthAdjust="spacingAndGlyphs"'
    ' font-family="sans-serif" font-size="15" fill="#2a7d2a" font-weight="bold">'
    "PilotNet explorer</text></svg>"
)


def logo_url() -> str:
    payload = base64.b64encode(LOGO_SVG.encode("utf-8")).decode("ascii")
    return f"data:image/svg+xml;base64,{payload}"
