"""A tab is built from what the tabs share, without a server: it renders its first frame."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
from app_helpers import sensitive_model, write_drive
from wire_helpers import wait_for

from app.session import ClientSession
from app.shared import Shared
from app.state import FrameKey
from pilotnet.model.roi import Roi

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def shared(tmp_path) -> Shared:
    return Shared.build([write_drive(tmp_path / "d.mcap", n=4)], sensitive_model())


def test_a_session_built_from_the_shared_things_renders_its_first_frame(shared, viser_tab):
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    try:
        wait_for(lambda: session.rendered.renders > 0, what="the first render")
        assert session.rendered.key == FrameKey(0, 0, "visualbackprop", Roi())
        assert session.rendered.monitor.shape[1] == 960
        assert shared.frame_cache.get(session.rendered.key) is not None, "shared with other tabs"
    finally:
        session.close()


def test_the_shared_object_is_frozen(shared):
    with pytest.raises(dataclasses.FrozenInstanceError):
        shared.model_label = "other"  # type: ignore[misc]


def test_importing_the_session_does_not_import_the_server():
    code = "import sys, app.session; print('app.server' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


def test_frames_are_numbered_from_0_in_the_slider_the_text_the_strip_and_export_names(
    shared, viser_tab
):
    from app.monitor import frame_text

    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    try:
        session.widgets.frame.value = 3
        wait_for(lambda: session.rendered.state and session.rendered.state.frame == 3)
        wait_for(lambda: "frame 3 (0-3)" in session.widgets.time.content, what="the time text")
        assert frame_text(3, 4) == "frame 3 (0-3)"  # the monitor's readout strip says the same
        assert "_frame00003_" in session.downloads.export_name("monitor", "png")
    finally:
        session.close()


def test_all_figures_as_a_zip_get_a_name_per_format(shared, viser_tab, monkeypatch):
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    names: list[str] = []
    monkeypatch.setattr(client, "send_file_download", lambda name, *_a, **_k: names.append(name))
    try:
        wait_for(lambda: session.rendered.renders > 0, what="the first render")
        session.widgets.fig_kind.value = "All of them (zip)"
        for fmt in ("png", "svg", "pdf"):
            session.widgets.fig_format.value = fmt
            session.downloads.export_paper_figure(None)
        assert len(names) == 3 and len(set(names)) == 3, names
        assert all(
            n.endswith(f"_figures_{f}.zip")
            for n, f in zip(names, ("png", "svg", "pdf"), strict=True)
        )
    finally:
        session.close()


def test_the_threshold_slider_shows_the_automatic_threshold_of_the_caption(
    shared, viser_tab, monkeypatch
):
    """With "Auto threshold" on, the disabled slider moves to the threshold the curves used, and
    unticking it goes on by hand from there."""
    from app import shiftview

    monkeypatch.setattr(shiftview, "DEBOUNCE_S", 0.05)
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    try:
        req = wait_for(lambda: session.panels.shift_key, what="the shift panel").request
        res = wait_for(lambda: session.curves.get(req), timeout=60, what="the curves")
        wait_for(lambda: session.panels.shift_key.pending is False, what="the curves drawn")
        shown = session.widgets.threshold.value
        assert shown == round(res.threshold, 2) and shown != 0.5
        session.widgets.auto.value = False
        assert session.snapshot().threshold == shown and not session.snapshot().auto_threshold
    finally:
        session.close()
