"""The Drive mode of a tab, built without a browser: the loop steps at its control rate whatever
the monitor shows, counts interventions, takes a person's steering and pushes, records a
readable MCAP that joins the recordings list, and hands the monitor back when stopped."""

from __future__ import annotations

import math
import time

import pytest
import torch
from app_helpers import sensitive_model, write_drive
from wire_helpers import wait_for

from app import driveloop
from app.driverec import STATE_TOPIC, drive_name
from app.export import MASK_TOPIC, PREDICTED_TOPIC
from app.session import ClientSession
from app.shared import Shared
from pilotnet.model.network import PilotNet
from pilotnet.model.roi import Roi


def hard_left_model(kappa: float = 0.05) -> PilotNet:
    """PilotNet that outputs `kappa` (1/m, left) whatever it sees."""
    model = PilotNet().eval()
    model.roi = Roi()  # type: ignore[attr-defined]
    with torch.no_grad():
        model.head[-1].weight.zero_()
        model.head[-1].bias.fill_(kappa)
    return model


@pytest.fixture
def make_tab(tmp_path, viser_tab):
    sessions = []

    def make(model=None, record=True):
        (tmp_path / "rec").mkdir(exist_ok=True)
        shared = Shared.build(
            [write_drive(tmp_path / "d.mcap", n=3)],
            model or sensitive_model(),
            record_dir=tmp_path / "rec" if record else None,
        )
        _server, client, _wire = viser_tab
        s = ClientSession(shared, client)
        s.start()
        sessions.append(s)
        wait_for(lambda: s.rendered.renders > 0, what="the first render")
        return s

    yield make
    for s in sessions:
        s.close()
        # A worker still inside the model when the test process exits aborts it: wait for them.
        assert s.curves.join(60) and s.drive.monitor.join(10) is None


def start(session, scenario="grass-edge", seed=10_123, rate=10):
    d = session.drive.dw
    d.scenario.value, d.random.value, d.seed.value, d.rate.value = scenario, False, seed, rate
    session.drive.start()
    runner = session.drive.runner
    wait_for(lambda: runner.latest() is not None, timeout=60, what="the drive to start")
    return runner


def test_the_loop_steps_at_its_rate_and_the_monitor_shows_the_live_frame(make_tab):
    session = make_tab()
    runner = start(session, rate=5)
    wait_for(lambda: runner.latest().index >= 3, what="three steps")
    t0, n0 = time.monotonic(), runner.latest().index
    time.sleep(2.0)
    t1, live = time.monotonic(), runner.latest()
    rate = (live.index - n0) / (t1 - t0)
    assert 0.6 * 5 <= rate <= 5 * 1.15, rate  # 5 Hz; a loaded machine may lag, never race
    assert live.counters.time_s == pytest.approx(live.index / 5), "sim time: one 1/rate a step"
    key = wait_for(lambda: session.rendered.key, what="a live frame")
    wait_for(lambda: session.rendered.key.recording < 0, what="the live frame on the monitor")
    assert session.rendered.monitor.shape[1] == 960
    assert runner.shown >= 1 and runner.shown + runner.skipped <= live.version
    del key


def test_a_model_that_always_steers_hard_left_is_counted_and_shown(make_tab):
    session = make_tab(hard_left_model())
    runner = start(session, rate=10)
    wait_for(lambda: runner.latest().counters.interventions >= 2, timeout=60, what="interventions")
    c = runner.latest().counters
    assert c.autonomy == pytest.approx((1 - 6.0 * c.interventions / c.network_s) * 100)
    wait_for(
        lambda: (
            "interventions" in session.drive.dw.counters.content
            and "autonomy" in session.drive.dw.counters.content
        ),
        what="the counters text",
    )


def test_pausing_stops_the_car_and_the_panels_draw_the_live_frame(make_tab):
    session = make_tab()
    runner = start(session)
    session.drive.dw.pause.value = True
    runner.pause(True)
    wait_for(
        lambda: (
            session.panels.layers_key is not None and session.panels.layers_key.frame.recording < 0
        ),
        timeout=60,
        what="the layers of the live frame",
    )
    n = runner.latest().index
    time.sleep(0.5)
    assert runner.latest().index == n, "paused: no step"
    runner.pause(False)
    wait_for(lambda: runner.latest().index > n, what="driving again")


def test_taking_over_steers_the_car_and_handing_back_returns_it_to_the_network(make_tab):
    session = make_tab(hard_left_model(0.0))
    runner = start(session)
    d = session.drive.dw
    d.steer.value = 0.04  # what the slider's callback receives when the person holds it
    wait_for(lambda: runner.latest().human and runner.latest().applied == 0.04, what="you steer")
    d.steer.value = 0.0
    wait_for(lambda: not runner.latest().human and runner.latest().applied == 0.0, what="hand back")
    d.steer.value = 0.04
    wait_for(lambda: runner.latest().human, what="you steer again")
    session.drive._hand_back()
    assert d.steer.value == 0.0 and runner.human is None


def test_a_push_moves_the_car_by_the_chosen_offset(make_tab):
    session = make_tab()
    runner = start(session)
    runner.pause(True)
    wait_for(runner.idle.is_set, what="the loop to pause")
    before = runner.latest()
    session.drive.dw.push_by.value = 0.6
    session.drive.push()
    wait_for(lambda: runner.latest().version > before.version, what="the push")
    moved = runner.latest().counters.lateral_offset_m - before.counters.lateral_offset_m
    assert moved == pytest.approx(0.6, abs=0.05)


def test_crafted_values_are_refused_or_clamped(make_tab):
    session = make_tab()
    runner = start(session)
    d = session.drive.dw
    d.steer.value = math.nan
    assert runner.human is None and d.steer.value == 0.0
    d.steer.value = 5.0  # beyond the slider: clamped to its end
    assert runner.human == pytest.approx(0.1)
    session.drive._hand_back()
    d.scenario.value = "<img src=x onerror=alert(1)>"
    notes = []
    session.drive._tell = lambda title, reason: notes.append(title)
    session.drive.start()
    assert notes == ["Drive not started"]


def test_record_writes_a_readable_mcap_with_the_networks_topics_and_lists_it(make_tab, tmp_path):
    from pilotnet.logs.reader import open_recording

    session = make_tab()
    runner = start(session)
    session.drive.toggle_record()
    wait_for(
        lambda: runner.recorder is not None and runner.recorder.steps >= 5,
        timeout=60,
        what="five recorded steps",
    )
    rec = runner.recorder
    session.drive.toggle_record()
    path = session.drive.recorded[-1]
    assert path.parent == tmp_path / "rec" and path == rec.path
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")], "no temporary left"
    with open_recording(path) as log:
        assert len(log) == rec.steps
        assert log.roi == session.drive.runner.roi
        assert log[0].image.shape == (360, 640, 3)
        assert log.steering_topic is not None
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert {PREDICTED_TOPIC, MASK_TOPIC, STATE_TOPIC, "/camera/image"} <= topics
    names = session.widgets.recording.options
    assert path.name in names and session.tab.catalog[-1].path == path
    assert session.shared.catalog[-1].frames == rec.steps


def test_a_recording_name_already_taken_gets_a_number(tmp_path):
    first = drive_name("grass-edge", 7, tmp_path, when=0.0)
    first.write_bytes(b"the user's file")
    second = drive_name("grass-edge", 7, tmp_path, when=0.0)
    assert second != first and second.name.endswith("_2.mcap")
    assert first.read_bytes() == b"the user's file"


def test_without_a_record_folder_the_record_button_is_disabled(make_tab):
    session = make_tab(record=False)
    assert session.drive.dw.record.disabled


def test_stop_hands_the_monitor_back_to_the_recording(make_tab, monkeypatch):
    session = make_tab()
    start(session)
    wait_for(lambda: session.rendered.key.recording < 0, what="the live frame")
    session.drive.stop()
    wait_for(lambda: session.rendered.key.recording == 0, what="the recording's frame again")
    assert not session.drive.runner.active


def test_each_drive_has_a_key_of_its_own():
    ids = {next(driveloop._DRIVE_IDS) for _ in range(3)}
    assert len(ids) == 3


def test_serve_hands_the_record_folder_to_the_explorer_and_refuses_a_missing_one(
    tmp_path, monkeypatch, capsys
):
    import types

    import app.server
    import pilotnet.commands.serve as serve_cmd
    from pilotnet.cli import main

    seen: dict = {}

    class FakeExplorer:
        def __init__(self, paths, model, host, port, model_label="", cache_mb=None, **kw):
            seen.update(kw)
            self.catalog, self.url, self.reachable_from_network = [], "http://127.0.0.1:1", False

        def stop(self):
            pass

    def interrupt(_seconds):
        raise KeyboardInterrupt

    monkeypatch.setattr(app.server, "Explorer", FakeExplorer)
    monkeypatch.setattr(serve_cmd, "time", types.SimpleNamespace(sleep=interrupt))
    assert main(["serve", "--model", "untrained", "--record-dir", str(tmp_path)]) == 0
    assert seen == {"record_dir": str(tmp_path)}
    assert main(["serve", "--model", "untrained", "--record-dir", str(tmp_path / "no")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith(f"--record-dir {tmp_path / 'no'}: no such folder")


def test_the_record_folder_is_listed_with_the_recordings(tmp_path):
    rec = tmp_path / "rec"
    rec.mkdir()
    old = write_drive(rec / "drive_old.mcap", n=2)
    shared = Shared.build(
        [write_drive(tmp_path / "d.mcap", n=2)], sensitive_model(), record_dir=rec
    )
    assert [i.path for i in shared.catalog] == [(tmp_path / "d.mcap").resolve(), old.resolve()]
    assert shared.record_dir == rec.resolve()


def test_each_tab_drives_its_own_car(tmp_path, viser_tab):
    from wire_helpers import WireClient

    server, first_client, _wire = viser_tab
    second_wire = WireClient(server.get_port())
    clients = wait_for(lambda: len(server.get_clients()) == 2 and server.get_clients())
    other = next(c for c in clients.values() if c.client_id != first_client.client_id)
    shared = Shared.build([write_drive(tmp_path / "d.mcap", n=2)], sensitive_model())
    tabs = [ClientSession(shared, c) for c in (first_client, other)]
    try:
        for s in tabs:
            s.start()
            wait_for(lambda s=s: s.rendered.renders > 0, what="the first render")
        a = start(tabs[0], scenario="grass-edge", seed=10_001)
        b = start(tabs[1], scenario="highway-traffic", seed=10_002)
        assert a.drive is not b.drive and a.drive.world.scenario != b.drive.world.scenario
        a.pause(True)
        wait_for(a.idle.is_set, what="the first tab's car to stop")
        n_a, n_b = a.latest().index, b.latest().index
        wait_for(lambda: b.latest().index >= n_b + 3, what="the second tab's car driving on")
        assert a.latest().index == n_a, "pausing one tab's car leaves the other's alone"
    finally:
        for s in tabs:
            s.close()
            assert s.curves.join(60) and s.drive.monitor.join(10) is None
        second_wire.close()
