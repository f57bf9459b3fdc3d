"""`pilotnet serve` and `pilotnet export` on the command line: models, errors, outputs."""

from __future__ import annotations

import cv2
import pytest
import torch
from app_helpers import write_drive

from pilotnet.cli import build_parser, main
from pilotnet.errors import CheckpointError
from pilotnet.model.checkpoint import resolve_model


def test_untrained_model_is_seeded_and_says_so():
    a, label, _ = resolve_model("untrained")
    b, _, _ = resolve_model("untrained")
    assert "untrained" in label
    for (ka, va), (_kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(va, vb), ka


def test_a_missing_model_file_is_a_one_line_error_naming_it(tmp_path):
    with pytest.raises(CheckpointError, match="nope.pt: no such file"):
        resolve_model(str(tmp_path / "nope.pt"))


def test_serve_help_offers_the_untrained_model(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--help"])
    out = capsys.readouterr().out
    assert "--model FILE" in out and "untrained" in out and "--port" in out


def test_serve_takes_a_frame_cache_size_and_refuses_a_negative_one(capsys):
    assert build_parser().parse_args(["serve", "--cache-mb", "64"]).cache_mb == 64
    assert build_parser().parse_args(["serve"]).cache_mb == 512
    for bad in ("-1", "lots"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["serve", "--cache-mb", bad])
        assert f"'{bad}' is not a whole number of megabytes" in capsys.readouterr().err


def test_serve_hands_the_cache_size_to_the_explorer_and_stops_it(monkeypatch, capsys):
    """From the command line to the server: the explorer gets --cache-mb, and Ctrl-C stops it."""
    import types

    import app.server
    import pilotnet.commands.serve as serve_cmd

    seen: dict = {}

    class FakeExplorer:
        def __init__(self, paths, model, host, port, model_label="", cache_mb=None):
            seen.update(host=host, cache_mb=cache_mb)
            self.catalog, self.url = [], "http://127.0.0.1:1"
            self.reachable_from_network = False

        def stop(self):
            seen["stopped"] = True

    def interrupt(_seconds):
        raise KeyboardInterrupt

    monkeypatch.setattr(app.server, "Explorer", FakeExplorer)
    monkeypatch.setattr(serve_cmd, "time", types.SimpleNamespace(sleep=interrupt))
    assert main(["serve", "--model", "untrained", "--cache-mb", "64"]) == 0
    assert seen == {"host": "127.0.0.1", "cache_mb": 64, "stopped": True}
    assert "PilotNet explorer: http://127.0.0.1:1" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--port", "-1"], "--port -1: not a port number"),
        (["--port", "70000"], "--port 70000: not a port number"),
        (["--host", "no-such-host.invalid"], "--host 'no-such-host.invalid': no such address"),
        (["--host", "192.0.2.1"], "--host '192.0.2.1': cannot listen there"),  # not this machine's
    ],
)
def test_serve_refuses_an_address_it_cannot_listen_on_at_once_in_one_line(argv, says, capsys):
    import time

    t0 = time.monotonic()
    assert main(["serve", "--model", "untrained", *argv]) == 1
    assert time.monotonic() - t0 < 10
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


def test_serve_on_the_network_prints_the_url_with_its_token_and_a_warning(tmp_path, capsys):
    """A real server on 0.0.0.0: the printed URL carries the token the server requires."""
    import types

    import pilotnet.commands.serve as serve_cmd

    def interrupt(_seconds):
        raise KeyboardInterrupt

    log = write_drive(tmp_path / "d.mcap", 2)
    saved = serve_cmd.time
    serve_cmd.time = types.SimpleNamespace(sleep=interrupt)
    try:
        assert (
            main(["serve", str(log), "--model", "untrained", "--host", "0.0.0.0", "--port", "0"])
            == 0
        )
    finally:
        serve_cmd.time = saved
    out = capsys.readouterr().out
    url = next(line for line in out.splitlines() if line.startswith("PilotNet explorer:"))
    assert "/?websocket=ws://127.0.0.1:" in url and "?token=" in url
    assert (
        "warning: listening on all of this machine's addresses, reachable from the network" in out
    )


def test_export_monitor_writes_a_png_and_refuses_to_overwrite(tmp_path, capsys):
    log = write_drive(tmp_path / "d.mcap", 3)
    out = tmp_path / "m.png"
    argv = [
        "export",
        "monitor",
        str(log),
        "--frame",
        "1",
        "--model",
        "untrained",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] == 960
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "m.png: already exists" in err[0]


def test_export_rejects_frames_outside_the_log(tmp_path, capsys):
    log = write_drive(tmp_path / "d.mcap", 3)
    assert (
        main(["export", "video", str(log), "--start", "1", "--end", "7", "--model", "untrained"])
        == 1
    )
    assert "outside the log's frames 0..2" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.mcap"]
