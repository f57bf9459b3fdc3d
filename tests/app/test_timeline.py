"""The timeline under the Frame slider: drawn for the tab's log, events and bookmarks a click away."""

from __future__ import annotations

import json

import numpy as np
import pytest
from app_helpers import sensitive_model, write_drive
from wire_helpers import wait_for

from app.session import ClientSession
from app.shared import Shared
from app.timeline import bookmarks_path, read_bookmarks, timeline_caption, timeline_svg
from pilotnet.analysis.timeline import TimelineData
from pilotnet.errors import PilotNetError


def test_the_svg_spans_the_log_and_carries_its_frame_count():
    data = TimelineData(
        np.arange(0, 10, 2), 10, np.linspace(-0.01, 0.01, 5), np.zeros(5), {"stability": np.ones(5)}
    )
    svg = timeline_svg(data, "stability")
    assert svg.startswith("<svg data-pilotnet-timeline") and 'data-total="10"' in svg
    assert svg.count("<polyline") == 3 and "data-marker" in svg
    assert timeline_svg(data, None).count("<polyline") == 2


def test_a_file_name_in_the_caption_is_escaped():
    data = TimelineData(np.arange(2), 2, np.zeros(2), np.zeros(2), source="<img src=x onerror=1>")
    caption = timeline_caption(data, None)
    assert "<img" not in caption and "&lt;img" in caption


def test_bookmarks_live_beside_the_log_and_a_damaged_file_is_one_line(tmp_path):
    log = write_drive(tmp_path / "d.mcap", n=2)
    before = log.read_bytes()
    bookmarks_path(log).write_text(json.dumps({"frames": "lots"}))
    with pytest.raises(PilotNetError, match=r"d.mcap.bookmarks.json: not a bookmarks file"):
        read_bookmarks(log)
    assert log.read_bytes() == before


@pytest.fixture
def shared(tmp_path) -> Shared:
    return Shared.build([write_drive(tmp_path / "d.mcap", n=6)], sensitive_model())


def test_a_tab_draws_the_computed_timeline_lists_events_and_keeps_bookmarks(shared, viser_tab):
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    try:
        wait_for(lambda: "<svg" in session.widgets.timeline.content, what="the timeline")
        assert session.timeline.data is not None and session.timeline.data.total == 6
        assert len(session.timeline._buttons) >= 1, "worth a look"
        session.timeline.go_to(4)
        wait_for(lambda: session.snapshot().frame == 4, what="the frame from an event")
        session.timeline.bookmark_current()
        log = shared.catalog[0].path
        assert read_bookmarks(log) == [4]
        assert [b.label for b in session.timeline._bookmark_buttons] == ["bookmark: frame 4"]
        session.timeline.go_to(99)  # past the end: the last frame
        wait_for(lambda: session.rendered.key.frame == 5, what="the clamped frame, shown")
    finally:
        session.close()
        shared.timelines.close()
