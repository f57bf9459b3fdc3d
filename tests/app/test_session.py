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
