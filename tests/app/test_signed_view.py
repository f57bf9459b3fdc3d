"""Signed evidence on the monitor: an option beside the magnitude overlay for the gradient methods."""

from __future__ import annotations

import numpy as np
import pytest
from app_helpers import road_frames, sensitive_model, write_drive
from wire_helpers import close_and_join, wait_for

from app import draw, inputs
from app.analysis import Analyzer
from app.evidence import SIGNED_METHODS, shows_signed, signed_row
from app.session import ClientSession
from app.shared import Shared
from pilotnet.explain.signed import signed_evidence, signed_overlay
from pilotnet.model.roi import Roi


def test_the_rows_roi_is_the_librarys_signed_overlay_at_display_size():
    model, frame = sensitive_model(), road_frames(1)[0]
    a = Analyzer(model).analyse(frame, Roi(), "gradient")
    row = signed_row(a, model, 960)
    ev = signed_evidence(model, a.x, "gradient")
    rh = row.shape[0]
    rw = 960 - 8 - int(round(rh * 960 / 540))
    ref = draw.resize(signed_overlay(a.roi_rgb, ev.left[0], ev.right[0]), rw, rh)
    assert np.abs(row[:, :rw].astype(int) - ref).max() <= 1
    assert (ev.left[0] > 0.2).any() and (ev.right[0] > 0.2).any(), "both sides have evidence"


def test_only_the_gradient_methods_have_a_sign():
    assert "visualbackprop" not in SIGNED_METHODS and "gradient" in SIGNED_METHODS
    assert not shows_signed("visualbackprop", True)
    assert shows_signed("gradient", True) and not shows_signed("gradient", False)


@pytest.mark.parametrize("value", [1, "yes", None, 0.0])
def test_a_checkbox_value_that_is_not_a_bool_is_refused(value):
    assert inputs.flag(value) is None
    assert inputs.flag(True) is True and inputs.flag(False) is False


def test_the_monitor_shows_signed_evidence_for_a_gradient_method_only(tmp_path, viser_tab):
    shared = Shared.build([write_drive(tmp_path / "d.mcap", n=2)], sensitive_model())
    _server, client, _wire = viser_tab
    session = ClientSession(shared, client)
    session.start()
    w = session.widgets
    try:
        wait_for(lambda: session.rendered.renders > 0, what="the first render")
        assert w.signed.disabled, "VisualBackProp has no sign"
        w.method.value = "gradient"
        wait_for(lambda: session.rendered.key.method == "gradient", what="the gradient mask")
        assert not w.signed.disabled
        magnitude = session.rendered.monitor
        w.signed.value = True
        wait_for(lambda: session.rendered.key.signed, what="the signed overlay")
        signed = session.rendered.monitor
        assert signed.shape == magnitude.shape
        expected = signed_row(session.rendered.analysis, shared.model, 960)
        rh = expected.shape[0]  # the salient-objects row is the monitor's last
        np.testing.assert_array_equal(signed[-rh:], expected)
        assert not np.array_equal(magnitude[-rh:], expected), "not the magnitude overlay"
        w.method.value = "visualbackprop"
        wait_for(lambda: session.rendered.key.method == "visualbackprop", what="back to VBP")
        assert not session.rendered.key.signed and w.signed.disabled
    finally:
        close_and_join(session)
