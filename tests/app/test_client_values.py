"""What a client sends is checked on the server: crafted messages (a browser's own, with values no
widget offers) are clamped or refused, never crash a worker, and long work ends with the tab."""

from __future__ import annotations

import math
import time

import pytest
from app_helpers import sensitive_model, write_drive
from wire_helpers import wait_for

from app import shiftview
from app.session import ClientSession
from app.shared import Shared
from app.shiftview import CurveRequest, CurveWorker, frame_sizes
from app.state import FrameKey
from pilotnet.model.roi import Roi

N_FRAMES = 6
# The test log's frames are 960 px wide and its ROI spans them: the shift sliders and the
# dilation follow that width (the paper's +-40 and 30 px of its 200-pixel input).
MAX_SHIFT, DILATION = frame_sizes(960)


@pytest.fixture
def tab(tmp_path, viser_tab):
    """(session, wire): a started tab on a 6-frame log, and the websocket its browser would use."""
    shared = Shared.build([write_drive(tmp_path / "d.mcap", n=N_FRAMES)], sensitive_model())
    _server, client, wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    wait_for(lambda: session.rendered.renders > 0, what="the first render")
    yield session, wire
    session.close()


def sent(session, wire, handle, value, field=None, expect=None):
    """Send `value` for `handle` as the browser would; wait until the state's `field` says
    `expect` (when given), then for the server to have handled the message."""
    before = handle.update_timestamp
    wire.set_value(handle, value)
    wait_for(lambda: handle.update_timestamp != before, what="the message to arrive")
    time.sleep(0.2)  # its callback runs in viser's thread pool
    if field is not None:
        wait_for(lambda: getattr(session.snapshot(), field) == expect, what=f"{field}={expect}")


@pytest.mark.parametrize(
    "widget, field, value, expect",
    [
        ("dilation", "dilation_px", 3000, 2 * DILATION),
        ("dilation", "dilation_px", -5, 0),
        ("c1", "class1_shift", -1000, -MAX_SHIFT),
        ("whole", "whole_shift", 10**9, MAX_SHIFT),
        ("step", "layer_step", 99, 5),
        ("fps", "fps", 0, 1.0),
        ("threshold", "threshold", 7.5, 0.99),
        ("frame", "frame", 10**6, N_FRAMES - 1),
    ],
)
def test_a_number_outside_a_sliders_range_is_clamped_and_shown_clamped(
    tab, widget, field, value, expect
):
    session, wire = tab
    handle = getattr(session.widgets, widget)
    sent(session, wire, handle, value, field, expect)
    assert handle.value == expect, "the browser is shown the value in force"


def test_a_number_that_is_not_finite_is_refused(tab):
    session, wire = tab
    for bad in (math.nan, math.inf):
        sent(session, wire, session.widgets.threshold, bad)
        assert session.snapshot().threshold == 0.5
        assert session.widgets.threshold.value == 0.5
    sent(session, wire, session.widgets.roi_left, math.nan)
    assert session.snapshot().roi_override is None
    assert session.widgets.roi_left.value == 0.0


def test_an_unknown_method_or_recording_is_refused_and_the_dropdown_goes_back(tab):
    session, wire = tab
    sent(session, wire, session.widgets.method, "nope")
    assert session.snapshot().method == "visualbackprop"
    assert session.widgets.method.value == "visualbackprop"
    sent(session, wire, session.widgets.recording, "other.mcap")
    assert session.snapshot().recording == 0 and session.widgets.recording.value == "d.mcap"
    renders = session.rendered.renders
    session.update(frame=1)  # the tab still answers
    wait_for(lambda: session.rendered.renders > renders and session.rendered.state.frame == 1)
    assert session.rendered.error is None


def test_a_frame_rate_of_zero_with_play_keeps_the_tab_playing(tab):
    """The rate is clamped to 1 frame/s; the worker keeps stepping through the frames."""
    session, wire = tab
    sent(session, wire, session.widgets.fps, 0, "fps", 1.0)
    sent(session, wire, session.widgets.play, True, "playing", True)
    wait_for(lambda: session.rendered.state.frame >= 2, timeout=10, what="playback at 1 frame/s")
    assert session.monitor._thread.is_alive() and session.rendered.error is None


def test_a_crafted_frame_range_or_figure_is_refused_with_a_notification(tab, monkeypatch):
    session, wire = tab
    notes: list[str] = []
    monkeypatch.setattr(
        session.client, "add_notification", lambda title, body="", **_: notes.append(title)
    )
    session.widgets.range.value = (4, 2)  # last before first
    session.downloads.start_export("video")
    assert notes == ["Nothing exported"] and session.downloads._thread is None
    session.widgets.fig_kind.value = "Figure 99"
    session.downloads.export_paper_figure(None)
    assert notes[-1] == "Nothing exported"
    sent(session, wire, session.widgets.steps, "<<<")  # not a button: nothing happens
    assert session.snapshot().frame == 0


def test_closing_the_tab_stops_its_export_at_the_next_frame(tab, monkeypatch):
    session, _wire = tab
    sent_files: list[str] = []
    monkeypatch.setattr(
        session.client, "send_file_download", lambda name, *_a, **_k: sent_files.append(name)
    )
    bar = session.widgets.progress
    session.downloads.start_export("analysed")
    wait_for(lambda: bar.value > 0, what="the export's first frame")
    session.close()
    assert session.downloads.join(timeout=10), "the export ended"
    assert not sent_files and bar.value < 100.0


def test_closing_a_curve_worker_stops_its_shift_test_and_stores_no_result(monkeypatch, tmp_path):
    from app_helpers import road_frames

    monkeypatch.setattr(shiftview, "DEBOUNCE_S", 0.01)
    started = []
    real = shiftview.shift_test

    def slow_shift_test(model, *args, **kwargs):
        started.append(time.monotonic())
        time.sleep(0.5)  # the test is under way when the tab closes
        return real(model, *args, **kwargs)

    monkeypatch.setattr(shiftview, "shift_test", slow_shift_test)
    worker = CurveWorker(sensitive_model(), lambda: None)
    req = CurveRequest(FrameKey(0, 0, "visualbackprop", Roi()), None, 30)
    worker.request(req, road_frames(1)[0], Roi(), "visualbackprop")
    wait_for(lambda: started, what="the shift test to start")
    worker.close()
    assert worker.join(timeout=5), "the worker ended"
    assert worker.store.get(req) is None, "an interrupted test leaves no result for other tabs"
    assert worker.store.claim(req) is None, "and the request can be computed again"


def test_a_crafted_signed_evidence_on_a_method_without_a_sign_shows_the_magnitude(tab):
    """viser casts a checkbox's value to bool ("yes" arrives as True): the state holds a bool, and
    the disabled checkbox ticked for VisualBackProp changes nothing the monitor shows."""
    session, wire = tab
    renders = session.rendered.renders
    sent(session, wire, session.widgets.signed, "yes", "signed", True)
    assert session.snapshot().signed is True
    wait_for(lambda: session.rendered.renders > renders, what="a render after the message")
    assert session.rendered.key.method == "visualbackprop" and not session.rendered.key.signed
