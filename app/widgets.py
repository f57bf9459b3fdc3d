"""The tab's GUI layout: the control panel (browsing, saliency, shift test, layers, ROI, export,
help) and the wide monitor panel with its three combined images. Handles only, no behaviour.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import viser

from app import assets, monitor
from app.catalog import RecordingInfo
from app.evidence import SIGNED_METHODS
from app.link import LINK_FIELD, LINK_JS
from app.shiftview import frame_sizes
from app.text import html_text, md_text
from app.timeline import TIMELINE_JS
from app.timeline_view import NO_MEASURE
from pilotnet.analysis.timeline import MEASURES
from pilotnet.explain.shift import DEFAULT_CLASS1_SHARE
from pilotnet.options import DEFAULT_METHOD, METHODS

FIGURE_LABELS = {
    "Mask creation (Fig. 3)": "mask_creation",
    "Salient objects (Fig. 4)": "salient_objects",
    "ROI panels (Fig. 7)": "roi_panels",
    "Steering vs shift (Fig. 8)": "steering_vs_shift",
    "Shift data (CSV)": "shift_csv",
    "All of them (zip)": "all",
}
FIGURE_FORMATS = ("png", "svg", "pdf")
JPEG_QUALITY = 85
# Layout rules kept here beside the widgets they fit (static/style.css holds the looks).
# GUI images are shown at their natural size, capped at the panel's width; capping their height
# too keeps the whole monitor in the window for any aspect ratio (the tabs above it and the
# panel's padding below take MONITOR_MARGIN_PX). Text from files (names) wraps instead of
# running under its neighbours.
MONITOR_MARGIN_PX = 84
LAYOUT_CSS = f"""
img[src^="blob:"] {{ max-height: calc(100vh - {MONITOR_MARGIN_PX}px); }}
.pilotnet-table td {{ overflow-wrap: anywhere; }}
.pilotnet-table th {{ white-space: nowrap; }}
p, li, code {{ overflow-wrap: anywhere; }}
"""
SIGNED_LABEL = "Signed evidence (left / right)"
SHIFT_SLIDERS = ("Class 1 shift", "Class 2 shift", "Whole-image shift")
SHIFT_TAB = "Shift test"
# Touching a shift slider brings the Shift test tab forward, where the shift shows (viser 1.1.1
# cannot select a tab from the server). Capture phase: the slider-key guard stops arrow keys at
# <body> on their way up.
SHIFT_TAB_JS = """(() => {
  if (window.__pilotnetShiftTab) return;
  window.__pilotnetShiftTab = true;
  const sliders = new Set(__SLIDERS__);
  const onShiftSlider = (target) => [...document.querySelectorAll("label")].some((label) => {
    const widget = sliders.has(label.textContent.trim()) && document.getElementById(label.htmlFor);
    return widget && widget.contains(target);
  });
  const press = (el) => {  // the dock's tabs answer the pointer, not a bare click()
    for (const type of ["pointerdown", "mousedown", "pointerup", "mouseup", "click"]) {
      const Kind = type.startsWith("pointer") ? PointerEvent : MouseEvent;
      el.dispatchEvent(new Kind(type, {bubbles: true, cancelable: true, button: 0, isPrimary: true}));
    }
  };
  const show = () => {
    const tab = [...document.querySelectorAll('[role="tab"]')].find(
      (t) => t.textContent.trim() === __TAB__);
    if (tab && tab.getAttribute("aria-selected") !== "true") press(tab);
  };
  const onInput = (event) => {
    if (!(event.target instanceof Element) || !onShiftSlider(event.target)) return;
    if (event.type === "keydown") setTimeout(show, 0);
    // After the drag: the synthetic pointer events must not end the slider's own.
    else document.addEventListener("pointerup", () => setTimeout(show, 0), {once: true});
  };
  document.addEventListener("pointerdown", onInput, true);
  document.addEventListener("keydown", onInput, true);
})();""".replace("__SLIDERS__", json.dumps(SHIFT_SLIDERS)).replace("__TAB__", json.dumps(SHIFT_TAB))

TRUST_TAB = "Trust"
TRUST_OPEN_LABEL = "Trust checks on (while this tab is shown)"
TRUST_IDLE = "Pause on a frame with this tab open: the checks are computed for it."
# viser 1.1.1 tells the server nothing about which tab of a panel is shown: the page ticks the
# Trust tab's own checkbox while that tab is selected and unticks it otherwise, so the checks run
# only while someone looks at them.
TRUST_TAB_JS = """(() => {
  if (window.__pilotnetTrustTab) return;
  window.__pilotnetTrustTab = true;
  const sync = () => {
    const tab = [...document.querySelectorAll('[role="tab"]')].find(
      (t) => t.textContent.trim() === __TAB__);
    const label = [...document.querySelectorAll("label")].find(
      (l) => l.textContent.trim() === __LABEL__);
    const box = label && document.getElementById(label.htmlFor);
    if (!tab || !box) return;
    const shown = tab.getAttribute("aria-selected") === "true";
    if (box.checked !== shown) box.click();
  };
  setInterval(sync, 300);
})();""".replace("__TAB__", json.dumps(TRUST_TAB)).replace(
    "__LABEL__", json.dumps(TRUST_OPEN_LABEL)
)


class Widgets:
    """One tab's widgets, built in the order they appear; the callbacks live in `Controls`."""

    def __init__(
        self,
        client: viser.ClientHandle,
        catalog: Sequence[RecordingInfo],
        first: int,
        model_label: str = "",
        levels: int = 5,
        model_lines: Sequence[str] = (),
        compare: bool = False,
    ):
        self.client = client
        gui = self.gui = client.gui
        gui.add_html(assets.style_html())
        gui.add_html(f"<style>{LAYOUT_CSS}</style>")
        gui.add_html(assets.script_html("slider_keys.js"))
        gui.add_html(assets.inline_script_html(SHIFT_TAB_JS))
        gui.add_html(assets.inline_script_html(TIMELINE_JS))
        gui.add_html(assets.inline_script_html(LINK_JS))
        gui.add_html(assets.inline_script_html(TRUST_TAB_JS))
        gui.add_html(
            f'<img src="{assets.logo_url()}" alt="PilotNet explorer" style="height:28px"/>'
        )
        n = max(1, catalog[first].frames) if catalog else 1
        with gui.add_folder("Recording"):
            self._add_browsing(gui, catalog, first, n)
        with gui.add_folder("Worth a look", expand_by_default=False) as self.worth:
            self.worth_note = gui.add_html("<small>the timeline is not ready yet</small>")
        with gui.add_folder("Bookmarks", expand_by_default=False) as self.bookmarks:
            self.bookmark = gui.add_button("Bookmark this frame")
        with gui.add_folder("Saliency"):
            self.method = gui.add_dropdown("Method", METHODS, initial_value=DEFAULT_METHOD)
            self.signed = gui.add_checkbox(
                SIGNED_LABEL,
                initial_value=False,
                disabled=DEFAULT_METHOD not in SIGNED_METHODS,
                hint="Gradient methods: what pushes the steering left (blue) and right (orange), "
                "instead of the magnitude. VisualBackProp has no sign.",
            )
        with gui.add_folder("Shift test"):
            self._add_shift_test(gui)
        with gui.add_folder("Layers"):
            self.step = gui.add_slider(
                "Build-up step", min=0, max=levels, step=1, initial_value=levels
            )
        with gui.add_folder("ROI", expand_by_default=False):
            self._add_roi(gui)
        with gui.add_folder("Export"):
            self._add_export(gui, n)
        with gui.add_folder("Help", expand_by_default=False):
            gui.add_markdown(assets.help_html())
            if model_label:
                gui.add_markdown(f"Model: <code>{md_text(model_label)}</code>")
            for line in model_lines:  # from the model's file and card: escaped
                gui.add_markdown(md_text(line))
        self._add_views(gui, compare)

    def _add_browsing(self, gui, catalog: Sequence[RecordingInfo], first: int, n: int) -> None:
        options = [i.label() for i in catalog] or ["(no recordings)"]
        self.recording = gui.add_dropdown(
            "Recording", tuple(options), initial_value=options[first if catalog else 0]
        )
        self.rec_info = gui.add_html(recordings_table(catalog))
        self.frame = gui.add_slider("Frame", min=0, max=max(1, n - 1), step=1, initial_value=0)
        self.timeline = gui.add_html("<small>timeline: waiting for the first frame</small>")
        self.timeline_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.timeline_measure = gui.add_dropdown(
            "Timeline",
            (NO_MEASURE, *(label for label, _sign in MEASURES.values())),
            initial_value=MEASURES["abs_error"][0],
        )
        self.time = gui.add_markdown("t = 0.00 s")
        self.steps = gui.add_button_group("Step", ("<<", "<", ">", ">>"))
        self.play = gui.add_checkbox("Play", initial_value=False)
        self.fps = gui.add_slider("Frame rate", min=1, max=30, step=1, initial_value=10)

    def _add_shift_test(self, gui) -> None:
        # Until the first frame says how wide the ROI is (`Controls.follow_roi_width`): the
        # paper's sizes, for an ROI as wide as PilotNet's input.
        r, dilation = frame_sizes(200)
        self.c1, self.c2, self.whole = (
            gui.add_slider(label, min=-r, max=r, step=1, initial_value=0) for label in SHIFT_SLIDERS
        )
        self.auto = gui.add_checkbox(
            f"Auto threshold (Class 1 = {DEFAULT_CLASS1_SHARE:.0%} of the ROI)",
            initial_value=True,
        )
        self.threshold = gui.add_slider(
            "Threshold", min=0.01, max=0.99, step=0.01, initial_value=0.5, disabled=True
        )
        self.dilation = gui.add_slider(
            "Dilation (px)", min=0, max=60, step=1, initial_value=dilation
        )

    def _add_roi(self, gui) -> None:
        self.roi_note = gui.add_markdown("")
        self.roi_left = gui.add_slider("ROI left", min=0.0, max=0.95, step=0.01, initial_value=0.0)
        self.roi_top = gui.add_slider("ROI top", min=0.0, max=0.95, step=0.01, initial_value=0.45)
        self.roi_width = gui.add_slider(
            "ROI width", min=0.05, max=1.0, step=0.01, initial_value=1.0
        )
        self.roi_height = gui.add_slider(
            "ROI height", min=0.05, max=1.0, step=0.01, initial_value=0.5
        )
        self.roi_save = gui.add_button("Save ROI next to the log")

    def _add_export(self, gui, n: int) -> None:
        self.link_out = gui.add_html("")
        self.link_in = gui.add_text(LINK_FIELD, initial_value="")  # hidden by LINK_JS
        self.export = gui.add_button("Export figure", icon=viser.Icon.PHOTO)
        self.fig_kind = gui.add_dropdown(
            "Paper figure", tuple(FIGURE_LABELS), initial_value=next(iter(FIGURE_LABELS))
        )
        self.fig_format = gui.add_dropdown("Format", FIGURE_FORMATS, initial_value="png")
        self.fig_export = gui.add_button("Export paper figure", icon=viser.Icon.CHART_LINE)
        self.range = gui.add_multi_slider(
            "Frames", min=0, max=max(1, n - 1), step=1, initial_value=(0, max(1, n - 1))
        )
        self.video = gui.add_button("Export video (MP4)", icon=viser.Icon.MOVIE)
        self.analysed = gui.add_button("Export analysed log (MCAP)", icon=viser.Icon.DATABASE)
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.cancel = gui.add_button("Cancel export", icon=viser.Icon.PLAYER_STOP, visible=False)

    def _add_views(self, gui, compare: bool = False) -> None:
        """The wide panel with the monitor, layers and shift-test images (and the comparison)."""
        self.panel = gui.add_panel()
        with self.panel.add_tab("Monitor", icon=viser.Icon.DEVICE_DESKTOP):
            blank = monitor.placeholder("loading ...", (monitor.WIDTH, 540))
            self.monitor = gui.add_image(blank, format="jpeg", jpeg_quality=JPEG_QUALITY)
        with self.panel.add_tab("Layers", icon=viser.Icon.STACK_2):
            self.layers = gui.add_image(
                monitor.placeholder("pause to see the layers", (monitor.WIDTH, 300)), format="jpeg"
            )
        with self.panel.add_tab(SHIFT_TAB, icon=viser.Icon.ARROWS_HORIZONTAL):
            self.shift = gui.add_image(
                monitor.placeholder("computing ...", (monitor.WIDTH, 300)), format="jpeg"
            )
        if compare:
            with self.panel.add_tab("Compare", icon=viser.Icon.ARROWS_LEFT_RIGHT):
                self.compare = gui.add_image(
                    monitor.placeholder("pause to compare", (monitor.WIDTH, 300)), format="jpeg"
                )
        with self.panel.add_tab(TRUST_TAB, icon=viser.Icon.SHIELD_CHECK):
            self.trust_open = gui.add_checkbox(
                TRUST_OPEN_LABEL,
                initial_value=False,
                hint="Ticked by the page while this tab is shown: the checks cost CPU.",
            )
            self.trust_text = gui.add_markdown(TRUST_IDLE)
            self.trust = gui.add_image(
                monitor.placeholder("open this tab to compute", (monitor.WIDTH, 300)),
                format="png",
            )
        self.panel.dock_left()
        self.panel.set_width(monitor.WIDTH + 40)
        gui.main_panel.dock_right()  # the 3D view gets the middle, between monitor and controls


def recordings_table(catalog: Sequence[RecordingInfo]) -> str:
    """The recordings as an HTML table (their names escaped: they come from the files)."""
    rows = "".join(
        f"<tr><td>{html_text(i.name)}</td><td>{'-' if i.error else f'{i.duration_s:.1f} s'}</td>"
        f"<td>{'-' if i.error else i.frames}</td>"
        f"<td>{'?' if i.error else ('yes' if i.has_steering else 'no')}</td></tr>"
        for i in catalog
    )
    return (
        '<table class="pilotnet-table"><tr><th>recording</th><th>duration</th><th>frames</th>'
        f"<th>steering</th></tr>{rows}</table>"
    )
