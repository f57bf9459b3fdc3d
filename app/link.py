"""A link that reopens the same view: log, frame, method, shifts, dilation and ROI in the page address.

The page keeps the view's query parameters (`?rec=drive.mcap&frame=57&method=gradcam&...`) in step
with the tab's state, so the address bar is always a link to what is on screen. (Not the
fragment: viser's client builds its websocket's URL from the page's, and a websocket URL may not
have one; and flat parameters, since the client rewrites the query it is opened with.) A page
opened on such a link hands the parameters to the server through a hidden text field, once;
the server parses it and sets the widgets one by one, so every value goes through the checks a
user's input does (`app.controls`, `app.inputs`). A link made with another model says so.
"""

from __future__ import annotations

import json
import threading
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass

from app.state import TabState, ViewState
from app.text import html_text
from pilotnet.model.roi import Roi

LINK_FIELD = "Link state"  # the hidden text field the page writes an opened link's fragment to
MAX_FRAGMENT = 2000  # characters: a fragment is a few dozen; anything longer is not ours

KEYS = ("rec", "frame", "method", "c1", "c2", "whole", "dilation", "roi", "model")

LINK_JS = """(() => {
  if (window.__pilotnetLink) return;
  window.__pilotnetLink = true;
  const keys = __KEYS__;
  const ours = (params) => {
    const out = new URLSearchParams();
    for (const k of keys) if (params.has(k)) out.set(k, params.get(k));
    return out.toString();
  };
  const incoming = ours(new URLSearchParams(location.search));
  let handedOver = !incoming;  // the address is left alone until the server has the link
  const field = () => {
    const label = [...document.querySelectorAll("label")].find((l) => l.textContent.trim() === __FIELD__);
    const row = label && label.closest("div") && label.closest("div").parentElement;
    return row ? row.querySelector("input") : null;
  };
  setInterval(() => {
    const input = field();
    if (input) {
      const label = [...document.querySelectorAll("label")].find((l) => l.textContent.trim() === __FIELD__);
      const row = label.closest("div").parentElement;
      if (row.style.display !== "none") row.style.display = "none";
      if (!handedOver) {
        Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set.call(input, incoming);
        input.dispatchEvent(new Event("input", {bubbles: true}));
        handedOver = true;
        return;
      }
    }
    const state = document.querySelector("[data-pilotnet-link]");
    const url = new window.URL(location.href);  // window.: in an onerror handler, URL is document.URL
    if (handedOver && state && state.dataset.pilotnetLink !== ours(url.searchParams)) {
      for (const [k, v] of new URLSearchParams(state.dataset.pilotnetLink)) url.searchParams.set(k, v);
      history.replaceState(null, "", url);
    }
  }, 300);
})();""".replace("__FIELD__", json.dumps(LINK_FIELD)).replace("__KEYS__", json.dumps(KEYS))


@dataclass(frozen=True)
class LinkState:
    """What a link carries; None for what it does not set."""

    recording: str | None = None
    frame: int | None = None
    method: str | None = None
    class1_shift: int | None = None
    class2_shift: int | None = None
    whole_shift: int | None = None
    dilation_px: int | None = None
    roi: Roi | None = None
    model: str | None = None


def fragment(s: ViewState, recording: str, model: str) -> str:
    """The address fragment for the tab's state."""
    fields = {
        "rec": recording,
        "frame": s.frame,
        "method": s.method,
        "c1": s.class1_shift,
        "c2": s.class2_shift,
        "whole": s.whole_shift,
        "dilation": s.dilation_px,
        "model": model,
    }
    if s.roi_override is not None:
        r = s.roi_override
        fields["roi"] = f"{r.left:g},{r.top:g},{r.width:g},{r.height:g}"
    return urllib.parse.urlencode(fields)


def _int(values: dict[str, list[str]], key: str) -> int | None:
    try:
        return int(values[key][0])
    except (KeyError, IndexError, ValueError):
        return None


def parse_fragment(text: str) -> LinkState:
    """A fragment as a LinkState; what is missing, malformed or out of range is left out."""
    if not isinstance(text, str) or len(text) > MAX_FRAGMENT:
        return LinkState()
    try:
        values = urllib.parse.parse_qs(text, max_num_fields=20)
    except ValueError:  # more fields than a link has
        return LinkState()
    roi = None
    if "roi" in values:
        try:
            roi = Roi.parse(values["roi"][0])
        except ValueError:
            roi = None

    def first(key: str) -> str | None:
        return values[key][0] if key in values else None

    return LinkState(
        recording=first("rec"),
        frame=_int(values, "frame"),
        method=first("method"),
        class1_shift=_int(values, "c1"),
        class2_shift=_int(values, "c2"),
        whole_shift=_int(values, "whole"),
        dilation_px=_int(values, "dilation"),
        roi=roi,
        model=first("model"),
    )


class LinkView:
    """Keeps the page's link in step with the tab, and opens a link handed over by the page."""

    def __init__(self, tab: TabState, w, model_label: str, warn: Callable[[str, str], None]):
        self.tab, self.w, self.model_label, self._warn = tab, w, model_label, warn
        self._shown = ""
        self._thread = threading.Thread(target=self._run, name="link", daemon=True)

    def wire(self) -> None:
        self.w.link_in.on_update(lambda _e: self.open(str(self.w.link_in.value)))

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self.tab.closed.wait(0.4):
            self.refresh()

    def refresh(self) -> None:
        info = self.tab.info()
        if info is None:
            return
        text = fragment(self.tab.snapshot(), info.name, self.model_label)
        if text != self._shown:
            self._shown = text
            safe = html_text(text)
            self.w.link_out.content = (
                f'<small><span data-pilotnet-link="{safe}"></span>'
                f'<a href="?{safe}">link to this view</a> (the address bar has it too)</small>'
            )

    def open(self, text: str) -> None:
        """Set the widgets as the link says, each through its own checks."""
        link = parse_fragment(text)
        w = self.w
        names = [i.name for i in self.tab.catalog]
        if link.recording is not None:
            if link.recording not in names:
                self._warn(f"the link's log {link.recording!r} is not served here", "Link")
                return
            w.recording.value = self.tab.catalog[names.index(link.recording)].label()
        if link.model is not None and link.model != self.model_label:
            self._warn(
                f"the link was made with model {link.model!r}; this explorer explains "
                f"{self.model_label!r}",
                "Link: another model",
            )
        if link.method is not None and link.method in w.method.options:
            w.method.value = link.method
        for handle, value in (
            (w.c1, link.class1_shift),
            (w.c2, link.class2_shift),
            (w.whole, link.whole_shift),
            (w.dilation, link.dilation_px),
        ):
            if value is not None:
                handle.value = int(min(max(value, handle.min), handle.max))
        info = self.tab.info()
        if link.roi is not None and info is not None and info.log_roi is None:
            r = link.roi
            w.roi_left.value, w.roi_top.value = r.left, r.top
            w.roi_width.value, w.roi_height.value = r.width, r.height
        if link.frame is not None:
            w.frame.value = int(min(max(link.frame, 0), max(0, self.tab.frame_count() - 1)))
