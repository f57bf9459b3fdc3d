"""The tab's GUI layout: the control panel (browsing, saliency, shift test, layers, ROI, export,
help) and the wide monitor panel with its three combined images. Handles only, no behaviour.
"""

from __future__ import annotations

import viser

from app import assets, monitor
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
JPEG_QUALITY = 85


class Controls:
    """Mixin that builds one tab's widgets as `gui_*` attributes (used by `ClientSession`)."""

    client: viser.ClientHandle

    def _build_gui(self) -> None:
        gui = self.client.gui
        cat = self.explorer.catalog
        gui.add_html(assets.style_html())
        gui.add_html(assets.script_html("slider_keys.js"))
        gui.add_html(
            f'<img src="{assets.logo_url()}" alt="PilotNet explorer" style="height:28px"/>'
        )
        with gui.add_folder("Recording"):
            options = [i.label() for i in cat] or ["(no recordings)"]
            first = self.state.recording
            self.gui_recording = gui.add_dropdown(
                "Recording", tuple(options), initial_value=options[first if cat else 0]
            )
            self.gui_rec_info = gui.add_html(self._recordings_table())
            n = max(1, cat[first].frames) if cat else 1
            self.gui_frame = gui.add_slider(
                "Frame", min=0, max=max(1, n - 1), step=1, initial_value=0
            )
            self.gui_time = gui.add_markdown("t = 0.00 s")
            self.gui_steps = gui.add_button_group("Step", ("<<", "<", ">", ">>"))
            self.gui_play = gui.add_checkbox("Play", initial_value=False)
            self.gui_fps = gui.add_slider("Frame rate", min=1, max=30, step=1, initial_value=10)
        with gui.add_folder("Saliency"):
            self.gui_method = gui.add_dropdown("Method", METHODS, initial_value=DEFAULT_METHOD)
        with gui.add_folder("Shift test"):
            self.gui_c1 = gui.add_slider("Class 1 shift", min=-40, max=40, step=1, initial_value=0)
            self.gui_c2 = gui.add_slider("Class 2 shift", min=-40, max=40, step=1, initial_value=0)
            self.gui_whole = gui.add_slider(
                "Whole-image shift", min=-40, max=40, step=1, initial_value=0
            )
            self.gui_auto = gui.add_checkbox(
                f"Auto threshold (Class 1 = {DEFAULT_CLASS1_SHARE:.0%} of the ROI)",
                initial_value=True,
            )
            self.gui_threshold = gui.add_slider(
                "Threshold", min=0.05, max=0.95, step=0.05, initial_value=0.5, disabled=True
            )
            self.gui_dilation = gui.add_slider(
                "Dilation (px)", min=0, max=60, step=1, initial_value=30
            )
        with gui.add_folder("Layers"):
            self.gui_step = gui.add_slider("Build-up step", min=0, max=5, step=1, initial_value=5)
        with gui.add_folder("ROI", expand_by_default=False):
            self.gui_roi_note = gui.add_markdown("")
            self.gui_roi_left = gui.add_slider(
                "ROI left", min=0.0, max=0.95, step=0.01, initial_value=0.0
            )
            self.gui_roi_top = gui.add_slider(
                "ROI top", min=0.0, max=0.95, step=0.01, initial_value=0.45
            )
            self.gui_roi_width = gui.add_slider(
                "ROI width", min=0.05, max=1.0, step=0.01, initial_value=1.0
            )
            self.gui_roi_height = gui.add_slider(
                "ROI height", min=0.05, max=1.0, step=0.01, initial_value=0.5
            )
            self.gui_roi_save = gui.add_button("Save ROI next to the log")
        with gui.add_folder("Export"):
            self.gui_export = gui.add_button("Export figure", icon=viser.Icon.PHOTO)
            self.gui_fig_kind = gui.add_dropdown(
                "Paper figure", tuple(FIGURE_LABELS), initial_value=next(iter(FIGURE_LABELS))
            )
            self.gui_fig_format = gui.add_dropdown(
                "Format", ("png", "svg", "pdf"), initial_value="png"
            )
            self.gui_fig_export = gui.add_button("Export paper figure", icon=viser.Icon.CHART_LINE)
            self.gui_range = gui.add_multi_slider(
                "Frames", min=0, max=max(1, n - 1), step=1, initial_value=(0, max(1, n - 1))
            )
            self.gui_video = gui.add_button("Export video (MP4)", icon=viser.Icon.MOVIE)
            self.gui_analysed = gui.add_button(
                "Export analysed log (MCAP)", icon=viser.Icon.DATABASE
            )
            self.gui_progress = gui.add_progress_bar(0.0, visible=False)
        with gui.add_folder("Help", expand_by_default=False):
            gui.add_markdown(assets.help_html())
            if self.explorer.model_label:
                gui.add_markdown(f"Model: `{self.explorer.model_label}`")

        self.panel = gui.add_panel()
        with self.panel.add_tab("Monitor", icon=viser.Icon.DEVICE_DESKTOP):
            blank = monitor.placeholder("loading ...", (monitor.WIDTH, 540))
            self.gui_monitor = gui.add_image(blank, format="jpeg", jpeg_quality=JPEG_QUALITY)
        with self.panel.add_tab("Layers", icon=viser.Icon.STACK_2):
            self.gui_layers = gui.add_image(
                monitor.placeholder("pause to see the layers", (monitor.WIDTH, 300)), format="jpeg"
            )
        with self.panel.add_tab("Shift test", icon=viser.Icon.ARROWS_HORIZONTAL):
            self.gui_shift = gui.add_image(
                monitor.placeholder("computing ...", (monitor.WIDTH, 300)), format="jpeg"
            )
        self.panel.dock_left()
        self.panel.set_width(monitor.WIDTH + 40)
        gui.main_panel.dock_right()  # the 3D view gets the middle, between monitor and controls

    def _recordings_table(self) -> str:
        rows = "".join(
            f"<tr><td>{i.name}</td><td>{'-' if i.error else f'{i.duration_s:.1f} s'}</td>"
            f"<td>{'-' if i.error else i.frames}</td>"
            f"<td>{'?' if i.error else ('yes' if i.has_steering else 'no')}</td></tr>"
            for i in self.explorer.catalog
        )
        return (
            '<table class="pilotnet-table"><tr><th>recording</th><th>duration</th><th>frames</th>'
            f"<th>steering</th></tr>{rows}</table>"
        )
