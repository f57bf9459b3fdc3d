"""The tab's controls: what each widget's callback does to the tab's state, and the ROI editor.

A callback only writes the new value into the `TabState` (the workers do the work), once it is
checked (`app.inputs`): a value outside a slider's range is clamped, one that is not a number or
not among a dropdown's options is refused, and the widget then shows what the state holds.
While a worker moves a widget itself (playback moving the Frame slider), `quietly` keeps the
widget's callback from echoing the value back.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import numpy as np
import viser

from app import inputs
from app.catalog import read_sidecar_roi, write_sidecar_roi
from app.evidence import SIGNED_METHODS
from app.shiftview import frame_sizes
from app.state import TabState
from app.text import md_text
from app.widgets import Widgets
from pilotnet.errors import PilotNetError
from pilotnet.model.roi import Roi

STEPS = {"<<": -10, "<": -1, ">": 1, ">>": 10}


class Controls:
    """Connects one tab's widgets to its state."""

    def __init__(
        self,
        widgets: Widgets,
        tab: TabState,
        default_roi: Roi,
        on_play: Callable[[], None],
    ):
        self.w = widgets
        self.tab = tab
        self.default_roi = default_roi
        self._on_play = on_play  # the monitor's worker restarts its playback clock
        self._quiet = False
        self._roi_width: int | None = None  # frame pixels the shift sizes were set for

    @contextlib.contextmanager
    def quietly(self) -> Iterator[None]:
        """Widgets set inside this block do not call back."""
        self._quiet = True
        try:
            yield
        finally:
            self._quiet = False

    def show_frame(self, i: int) -> None:
        """Move the Frame slider to `i` without it calling back (the state already says `i`)."""
        with self.quietly():
            self.w.frame.value = i

    def follow_roi_width(self, roi_width: int) -> None:
        """Set the shift sliders' range and the dilation for an ROI `roi_width` frame pixels wide,
        when that width changes (another recording or frame size, an ROI edit): the paper's +-40
        and 30 px of its 200-pixel input, as fractions of the ROI (`shiftview.frame_sizes`).
        A dilation set by hand or by a link (not the last default) is kept, within the range."""
        if roi_width == self._roi_width:
            return
        last_default = frame_sizes(self._roi_width or 200)[1]  # the widgets' initial one first
        self._roi_width = roi_width
        r, dilation = frame_sizes(roi_width)
        s, w = self.tab.snapshot(), self.w
        top = max(60, 2 * dilation)
        if s.dilation_px != last_default:
            dilation = min(s.dilation_px, top)
        sliders = ((w.c1, "class1_shift"), (w.c2, "class2_shift"), (w.whole, "whole_shift"))
        shifts = {f: int(np.clip(getattr(s, f), -r, r)) for _, f in sliders}
        self.tab.update(dilation_px=dilation, **shifts)  # the state first: the widgets show it
        with self.quietly():
            for h, field in sliders:
                h.value = shifts[field]  # first: inside both the old range and the new
                h.min, h.max = -r, r
            w.dilation.max = top
            w.dilation.value = dilation

    def wire(self) -> None:
        w = self.w

        def on(handle, fn):
            handle.on_update(lambda _event: None if self._quiet else fn())

        on(w.frame, lambda: self._number(w.frame, "frame", int, self.tab.frame_count() - 1))
        on(w.method, self._choose_method)
        for handle, field in (
            (w.c1, "class1_shift"),
            (w.c2, "class2_shift"),
            (w.whole, "whole_shift"),
            (w.dilation, "dilation_px"),
            (w.step, "layer_step"),
        ):
            on(handle, lambda h=handle, f=field: self._number(h, f, int))
        on(w.threshold, lambda: self._number(w.threshold, "threshold", float))
        on(w.fps, lambda: self._number(w.fps, "fps", float))
        on(w.auto, self._toggle_auto)
        on(w.signed, lambda: self._flag(w.signed, "signed"))
        on(w.trust_open, lambda: self._flag(w.trust_open, "trust_open"))
        on(w.play, self._toggle_play)
        on(w.recording, self._select_recording)
        for h in (w.roi_left, w.roi_top, w.roi_width, w.roi_height):
            on(h, self._roi_moved)
        w.steps.on_click(lambda event: self._step(str(event.target.value)))
        w.roi_save.on_click(lambda event: self.save_roi(event.client))

    def _number(self, handle, field: str, kind: type, hi: float | None = None) -> None:
        """The slider's value, clamped, into the state's `field`; a refused one is put back."""
        v = inputs.slider(handle, hi)
        if v is None:
            value = getattr(self.tab.snapshot(), field)
        else:
            value = int(round(v)) if kind is int else float(v)
            self.tab.update(**{field: value})
        if handle.value != value:
            with self.quietly():
                handle.value = value

    def _flag(self, handle, field: str) -> None:
        """A checkbox's value into the state's `field`; one that is not a bool is put back."""
        v = inputs.flag(handle.value)
        if v is None:
            with self.quietly():
                handle.value = bool(getattr(self.tab.snapshot(), field))
            return
        self.tab.update(**{field: v})

    def _choose_method(self) -> None:
        method = inputs.choice(self.w.method.value, self.w.method.options)
        if method is None:  # not a method this explorer has: the dropdown goes back
            with self.quietly():
                # viser defines `value`'s setter apart from its getter: mypy sees no setter.
                self.w.method.value = self.tab.snapshot().method  # type: ignore[misc]
            return
        self.w.signed.disabled = method not in SIGNED_METHODS  # VisualBackProp has no sign
        self.tab.update(method=method)

    def _toggle_auto(self) -> None:
        auto = bool(self.w.auto.value)
        self.w.threshold.disabled = auto
        if auto:
            self.tab.update(auto_threshold=True)
            return
        # By hand from where the automatic threshold was (the slider shows it).
        v = inputs.slider(self.w.threshold)
        threshold = self.tab.snapshot().threshold if v is None else float(v)
        self.tab.update(auto_threshold=False, threshold=threshold)

    def show_auto_threshold(self, threshold: float) -> None:
        """Show the threshold the automatic one came to on the (disabled) Threshold slider."""
        if not self.tab.snapshot().auto_threshold:
            return
        value = min(max(round(threshold, 2), self.w.threshold.min), self.w.threshold.max)
        if self.w.threshold.value != value:
            with self.quietly():
                self.w.threshold.value = value

    def _toggle_play(self) -> None:
        self._on_play()
        self.tab.update(playing=bool(self.w.play.value))

    def _step(self, which: str) -> None:
        n = self.tab.frame_count()
        delta = STEPS.get(which)
        if delta is None:
            return  # not one of the buttons
        self.w.frame.value = int(np.clip(self.tab.snapshot().frame + delta, 0, max(0, n - 1)))

    def _select_recording(self) -> None:
        labels = [i.label() for i in self.tab.catalog]
        value = self.w.recording.value
        if inputs.choice(value, labels) is None:
            info = self.tab.info()
            if info is not None:  # not a recording of this server: the dropdown goes back
                with self.quietly():
                    self.w.recording.value = info.label()
            return
        idx = labels.index(value)
        info = self.tab.catalog[idx]
        self.tab.update(recording=idx, frame=0, roi_override=None, playing=False)
        last = max(1, info.frames - 1)
        with self.quietly():
            self.w.play.value = False
            self.w.frame.max = last
            self.w.frame.value = 0
            self.w.range.max = last
            self.w.range.value = (0, last)
        self.sync_roi()

    def sync_roi(self) -> None:
        """Show the ROI in force for the selected log; editable only when the log carries none."""
        info = self.tab.info()
        if info is None or info.error:
            return
        if info.log_roi is not None:
            roi, editable = info.log_roi, False
            note = "This log carries its own ROI (shown; not editable)."
        else:
            try:
                side = read_sidecar_roi(info.path)
            except PilotNetError:
                side = None
            roi, editable = side or self.default_roi, True
            note = (
                f"No ROI in this log: {'your saved ROI' if side else 'the model default'} is used. "
                f"Move the sliders; saving writes <code>{md_text(info.path.name)}.roi.json</code> "
                "next to the log."
            )
        w = self.w
        with self.quietly():
            for h, v in (
                (w.roi_left, roi.left),
                (w.roi_top, roi.top),
                (w.roi_width, roi.width),
                (w.roi_height, roi.height),
            ):
                h.value = round(float(v), 2)
                h.disabled = not editable
            w.roi_save.disabled = not editable
            w.roi_note.content = note

    def _show_roi(self, roi: Roi | None) -> None:
        """Put the ROI sliders back on `roi` (None: the ROI in force without the user's edit)."""
        if roi is None:
            self.sync_roi()
            return
        w = self.w
        with self.quietly():
            for h, v in zip(
                (w.roi_left, w.roi_top, w.roi_width, w.roi_height),
                (roi.left, roi.top, roi.width, roi.height),
                strict=True,
            ):
                h.value = round(float(v), 2)

    def _roi_moved(self) -> None:
        info = self.tab.info()
        if info is None or info.log_roi is not None:
            return  # the log's own ROI is not editable
        w = self.w
        left, top, width, height = (
            inputs.slider(h) for h in (w.roi_left, w.roi_top, w.roi_width, w.roi_height)
        )
        if left is None or top is None or width is None or height is None:
            self._show_roi(self.tab.snapshot().roi_override)  # refused: back to the ROI in force
            return
        width = min(width, 1.0 - left)
        height = min(height, 1.0 - top)
        try:
            self.tab.update(roi_override=Roi(left, top, width, height))
        except ValueError:
            pass

    def save_roi(self, client: viser.ClientHandle | None) -> None:
        info, roi = self.tab.info(), self.tab.snapshot().roi_override
        target = client or self.w.client
        if info is None or roi is None:
            target.add_notification(
                "Nothing to save", "Move the ROI sliders first.", auto_close_seconds=4
            )
            return
        try:
            side = write_sidecar_roi(info.path, roi)
        except OSError as e:
            target.add_notification("ROI not saved", f"{info.path}: {e}", color="red")
            return
        target.add_notification("ROI saved", str(side), auto_close_seconds=4)
