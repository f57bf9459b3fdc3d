"""Who may open a tab: the Origin of every websocket checked against the server's own address,
and a token in the websocket's URL when the server listens beyond loopback.

Any web page the user visits can open a websocket to a server on 127.0.0.1; only the browser's
Origin header says which page asked. viser (checked against 1.1.1) has no option for this, so
`install` puts a check first among its websocket server's connect callbacks, which run once the
handshake is done and before anything is sent or read: a refused connection is closed there
(code 1008) and never becomes a client. It relies on three private names of viser's
`infra.WebsockServer` (`_client_connect_cb`, `_live_connections`, and `ViserServer.
_websock_server`), and refuses to start when they are missing, so a viser that changed them
fails loudly (tests/app/test_access.py) instead of serving unguarded.

viser's client connects its websocket to the page's own address without the query string, so
the token travels in the `websocket` parameter viser's client reads: the URL printed at start-up
is `http://HOST:PORT/?websocket=ws://HOST:PORT/?token=TOKEN`.
"""

from __future__ import annotations

import hmac
import ipaddress
import secrets
import sys
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass

import viser

REFUSED = 1008  # websocket close code: policy violation
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
WILDCARD_HOSTS = ("", "0.0.0.0", "::")


def is_loopback(host: str) -> bool:
    """Whether `host` (a name or address, IPv6 with or without brackets) is this machine only."""
    host = host.strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


def _host_port(authority: str, default_port: int) -> tuple[str, int] | None:
    """("host", port) of a Host header or an Origin's netloc; None when it does not parse."""
    try:
        parts = urllib.parse.urlsplit(f"//{authority}")
        return (parts.hostname or "").lower(), parts.port or default_port
    except ValueError:
        return None


@dataclass(frozen=True)
class AccessPolicy:
    """Which websocket openings the server at `host`:`port` accepts."""

    host: str  # the address it listens on
    port: int
    token: str | None = None  # required in the websocket URL's query when set

    def refusal(self, origin: str | None, host_header: str | None, path: str) -> str | None:
        """Why an opening with these headers and request path is refused; None to accept it."""
        if not origin:
            return "no Origin header"
        o = urllib.parse.urlsplit(origin)
        if o.scheme not in ("http", "https"):
            return f"Origin {origin!r} is not a web page"
        origin_hp = _host_port(o.netloc, 443 if o.scheme == "https" else 80)
        host_hp = _host_port(host_header or "", 80)
        if origin_hp is None or host_hp is None:
            return f"Origin {origin!r} or Host {host_header!r} does not parse"
        if origin_hp[1] != self.port:
            return f"Origin {origin!r} is not this server (port {self.port})"
        if is_loopback(self.host):
            # A page from anywhere else, and a DNS name rebound to 127.0.0.1, are refused here.
            if not (is_loopback(origin_hp[0]) and is_loopback(host_hp[0])):
                return f"Origin {origin!r} is not this server (loopback only)"
        elif self.host not in WILDCARD_HOSTS and origin_hp[0] != self.host.strip("[]").lower():
            return f"Origin {origin!r} is not this server ({self.host})"
        elif origin_hp != host_hp:
            return f"Origin {origin!r} is not the page's server {host_header!r}"
        if self.token is not None:
            given = urllib.parse.parse_qs(urllib.parse.urlsplit(path).query).get("token", [""])[0]
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return "missing or wrong token"
        return None

    def url(self) -> str:
        """The address to open in a browser (with the token, when there is one)."""
        host = "127.0.0.1" if self.host in WILDCARD_HOSTS else self.host
        if ":" in host:
            host = f"[{host.strip('[]')}]"
        base = f"http://{host}:{self.port}"
        if self.token is None:
            return base
        return f"{base}/?websocket=ws://{host}:{self.port}/?token={self.token}"


class Gate:
    """The check installed on one viser server; remembers the clients it refused."""

    def __init__(self, policy: Callable[[], AccessPolicy]):
        self.policy = policy
        self.refused: set[int] = set()

    async def check(self, live: dict, conn) -> None:
        raw = live.get(conn.client_id)
        request = getattr(raw, "request", None)
        reason: str | None
        if request is None:
            reason = "no handshake request to check"
        else:
            h = request.headers
            reason = self.policy().refusal(h.get("Origin"), h.get("Host"), request.path)
        if reason is None:
            return
        self.refused.add(conn.client_id)
        print(f"pilotnet explorer: refused a connection: {reason}", file=sys.stderr)
        if raw is not None:
            await raw.close(REFUSED, reason.encode()[:120].decode(errors="ignore"))


def install(server: viser.ViserServer, policy: Callable[[], AccessPolicy]) -> Gate:
    """Check every websocket that `server` accepts from now on; close any that came before."""
    ws = getattr(server, "_websock_server", None)
    callbacks = getattr(ws, "_client_connect_cb", None)
    live = getattr(ws, "_live_connections", None)
    if ws is None or not isinstance(callbacks, list) or not isinstance(live, dict):
        raise RuntimeError(
            f"viser {viser.__version__} has changed its websocket server (app/access.py knows "
            "1.1.1): the explorer will not serve without its Origin check"
        )
    gate = Gate(policy)

    async def check(conn) -> None:
        await gate.check(live, conn)

    callbacks.insert(0, check)
    ws.disconnect_all_clients()  # a connection that came before the check: it reconnects
    return gate
