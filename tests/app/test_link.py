"""A link reopens the same view: the state in the page address, applied through the widgets' checks."""

from __future__ import annotations

import urllib.parse

import pytest
from app_helpers import sensitive_model, write_drive
from wire_helpers import wait_for

from app.link import LinkState, fragment, parse_fragment
from app.session import ClientSession
from app.shared import Shared
from app.state import ViewState
from pilotnet.model.roi import Roi


def test_a_fragment_round_trips_the_state_and_drops_what_is_malformed():
    s = ViewState(frame=57, method="gradcam", class1_shift=12, roi_override=Roi(0.1, 0.4, 0.8, 0.5))
    link = parse_fragment(fragment(s, "drive.mcap", "shipped"))
    assert link == LinkState(
        "drive.mcap", 57, "gradcam", 12, 0, 0, s.dilation_px, s.roi_override, "shipped"
    )
    bad = parse_fragment("frame=lots&c1=&roi=2,2,2,2&rec=x")
    assert (
        bad.frame is None and bad.class1_shift is None and bad.roi is None and bad.recording == "x"
    )
    assert parse_fragment("x" * 5000) == LinkState()
    assert parse_fragment("&".join(f"k{i}=1" for i in range(50))) == LinkState()


@pytest.fixture
def shared(tmp_path) -> Shared:
    logs = [write_drive(tmp_path / "a.mcap", n=4), write_drive(tmp_path / "b.mcap", n=9)]
    return Shared.build(logs, sensitive_model(), "test model")


def test_opening_a_link_sets_log_frame_method_shifts_and_roi(shared, viser_tab):
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    try:
        wait_for(lambda: session.rendered.renders > 0, what="the first render")
        text = (
            "rec=b.mcap&frame=7&method=gradcam&c1=12&c2=-5&whole=3&dilation=20&roi=0.1,0.4,0.8,0.5"
        )
        session.link.open(text)
        s = session.snapshot()
        assert (s.recording, s.frame, s.method) == (1, 7, "gradcam")
        assert (s.class1_shift, s.class2_shift, s.whole_shift, s.dilation_px) == (12, -5, 3, 20)
        assert s.roi_override == Roi(0.1, 0.4, 0.8, 0.5)
        session.link.refresh()
        shown = session.widgets.link_out.content
        assert urllib.parse.quote("rec=b.mcap", safe="") in shown or "rec=b.mcap" in shown
    finally:
        session.close()


def test_a_link_out_of_range_is_clamped_and_an_unknown_log_is_refused(shared, viser_tab):
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    try:
        session.link.open("rec=b.mcap&frame=999&c1=100000&method=evil")
        s = session.snapshot()
        assert (
            s.frame == 8
            and s.class1_shift == session.widgets.c1.max
            and s.method == "visualbackprop"
        )
        session.link.open("rec=nope.mcap&frame=2")
        assert session.snapshot().recording == 1 and session.snapshot().frame == 8
    finally:
        session.close()
