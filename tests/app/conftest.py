"""Fixtures for the explorer's tests: a bare viser server with one tab connected over a real
websocket (`wire_helpers.WireClient`)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import viser

sys.path.insert(0, str(Path(__file__).resolve().parent))  # wire_helpers, beside this file

from wire_helpers import WireClient, wait_for  # noqa: E402


@pytest.fixture
def viser_tab():
    """(server, ClientHandle, WireClient): one connected tab on a bare viser server."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    wire = WireClient(server.get_port())
    client = wait_for(lambda: next(iter(server.get_clients().values()), None), what="the client")
    yield server, client, wire
    wire.close()
    server.stop()
