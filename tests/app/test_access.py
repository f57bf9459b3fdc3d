"""Only the server's own pages open a tab: the Origin of each websocket is checked, and a token
is required when the server listens beyond loopback."""

from __future__ import annotations

import pytest
import viser
from app_helpers import sensitive_model, write_drive
from wire_helpers import WireClient, wait_for

from app import access
from app.access import AccessPolicy
from app.server import Explorer

P = 8123


def test_a_loopback_server_accepts_its_own_pages_by_any_loopback_name():
    policy = AccessPolicy("127.0.0.1", P)
    for origin in (f"http://127.0.0.1:{P}", f"http://localhost:{P}", f"http://[::1]:{P}"):
        assert policy.refusal(origin, f"127.0.0.1:{P}", "/") is None, origin


@pytest.mark.parametrize(
    "origin, host, why",
    [
        ("http://evil.example.com", f"127.0.0.1:{P}", "not this server"),
        (f"http://127.0.0.1:{P + 1}", f"127.0.0.1:{P}", "not this server"),
        (f"http://evil.example.com:{P}", f"evil.example.com:{P}", "loopback only"),  # rebinding
        (None, f"127.0.0.1:{P}", "no Origin"),
        ("null", f"127.0.0.1:{P}", "not a web page"),
        (f"file://127.0.0.1:{P}", f"127.0.0.1:{P}", "not a web page"),
    ],
)
def test_a_loopback_server_refuses_other_pages(origin, host, why):
    assert why in AccessPolicy("127.0.0.1", P).refusal(origin, host, "/")


def test_a_network_server_wants_the_token_and_a_same_origin_page():
    policy = AccessPolicy("0.0.0.0", P, token="s3cret")
    page = f"http://192.168.1.5:{P}"
    assert policy.refusal(page, f"192.168.1.5:{P}", "/?token=s3cret") is None
    assert "token" in policy.refusal(page, f"192.168.1.5:{P}", "/")
    assert "token" in policy.refusal(page, f"192.168.1.5:{P}", "/?token=s3cre")
    assert "not the page's server" in policy.refusal(
        "http://evil.example.com:8123", f"192.168.1.5:{P}", "/?token=s3cret"
    )
    bound = AccessPolicy("192.168.1.5", P, token="t")
    assert "not this server" in bound.refusal(f"http://10.0.0.1:{P}", f"10.0.0.1:{P}", "/?token=t")


def test_the_url_carries_the_token_to_the_websocket():
    assert AccessPolicy("127.0.0.1", P).url() == f"http://127.0.0.1:{P}"
    url = AccessPolicy("0.0.0.0", P, token="abc").url()
    assert url == f"http://127.0.0.1:{P}/?websocket=ws://127.0.0.1:{P}/?token=abc"


def test_the_check_is_installed_first_and_refuses_to_run_on_a_viser_it_does_not_know():
    """If viser renames what the check hooks into, this fails (and the explorer will not start)."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        access.install(server, lambda: AccessPolicy("127.0.0.1", server.get_port()))
        first = server._websock_server._client_connect_cb[0]
        assert first.__qualname__.startswith("install.")
    finally:
        server.stop()

    class Changed:
        _websock_server = object()

    with pytest.raises(RuntimeError, match="has changed its websocket server"):
        access.install(Changed(), lambda: AccessPolicy("127.0.0.1", 1))  # type: ignore[arg-type]


@pytest.fixture
def explorer(tmp_path):
    ex = Explorer([write_drive(tmp_path / "d.mcap", n=3)], sensitive_model(), port=0)
    yield ex
    ex.stop()


def test_a_websocket_from_a_foreign_origin_is_closed_before_it_gets_anything(explorer):
    wire = WireClient(explorer.port, origin="http://evil.example.com")
    wait_for(wire.closed.is_set, timeout=10, what="the server to close the connection")
    assert wire.ws.close_code == access.REFUSED
    assert wire.received == 0 and not explorer.sessions


def test_a_websocket_from_the_servers_own_page_gets_a_tab(explorer):
    wire = WireClient(explorer.port, origin=f"http://localhost:{explorer.port}")
    wait_for(lambda: explorer.sessions, what="a session")
    wait_for(lambda: wire.received > 0, what="messages")
    wire.close()


def test_with_a_token_only_a_websocket_that_carries_it_gets_a_tab(tmp_path):
    ex = Explorer([write_drive(tmp_path / "d.mcap", n=3)], sensitive_model(), port=0, token="s3")
    try:
        assert ex.url.endswith("/?token=s3")
        without = WireClient(ex.port)
        wait_for(without.closed.is_set, timeout=10, what="the tokenless connection closed")
        assert without.received == 0 and not ex.sessions
        with_token = WireClient(ex.port, path="/?token=s3")
        wait_for(lambda: ex.sessions, what="a session for the token's holder")
        with_token.close()
    finally:
        ex.stop()


def test_a_server_listening_beyond_loopback_makes_up_a_token(tmp_path):
    ex = Explorer([write_drive(tmp_path / "d.mcap", n=3)], sensitive_model(), "0.0.0.0", 0)
    try:
        assert ex.reachable_from_network and ex.policy.token and len(ex.policy.token) >= 24
        assert ex.url.endswith(f"?token={ex.policy.token}")
    finally:
        ex.stop()
