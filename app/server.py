"""The viser server: what the tabs share, and one `ClientSession` per browser tab."""

from __future__ import annotations

import collections
import threading
from pathlib import Path

import torch
import viser

from app.access import AccessPolicy, install, is_loopback, new_token
from app.catalog import RecordingInfo
from app.lrucache import LruCache
from app.session import ClientSession
from app.shared import Shared


class Explorer:
    """The server: the shared model, recordings and caches, and a `ClientSession` per tab.

    Run it inside `app.threads.compute_threads()`, as `pilotnet serve` does: every tab has
    workers of its own, and each compute call is best run on one thread.
    """

    def __init__(
        self,
        paths: list[str | Path],
        model: torch.nn.Module,
        host: str = "127.0.0.1",
        port: int = 8080,
        model_label: str = "",
        verbose: bool = False,
        cache_mb: int = 512,
        token: str | None = None,
        analysis: list[str | Path] | None = None,
        compare: torch.nn.Module | None = None,
        compare_label: str = "",
        record_dir: str | Path | None = None,
    ):
        """`token`: required in every websocket's URL; None makes one up when `host` is not
        loopback (the server is then reachable from the network), and requires none otherwise.
        `analysis`: folders holding `pilotnet analyse` tables (`<log stem>.parquet`); a table
        beside its log is found without it. `compare`: a second model, shown beside the first.
        `record_dir`: the folder live drives are recorded into (listed with the recordings)."""
        self.shared = Shared.build(
            paths,
            model,
            model_label,
            cache_mb,
            analysis=analysis or (),
            compare=compare,
            compare_label=compare_label,
            record_dir=record_dir,
        )
        self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
        if token is None and not is_loopback(host):
            token = new_token()
        self.policy = AccessPolicy(host, self.server.get_port(), token)
        self.gate = install(self.server, lambda: self.policy)
        # The share button is the only part of the client that reaches the internet.
        self.server.gui.configure_theme(
            show_share_button=False,
            control_width="large",
            titlebar_content=None,
            brand_color=(42, 125, 42),
        )
        self.sessions: dict[int, ClientSession] = {}
        self.recent_stats: collections.deque = collections.deque(maxlen=16)  # of closed tabs
        self._lock = threading.Lock()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    @property
    def catalog(self) -> tuple[RecordingInfo, ...]:
        return self.shared.catalog

    @property
    def frame_cache(self) -> LruCache:
        return self.shared.frame_cache

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The address to open, with the token when one is required."""
        return self.policy.url()

    @property
    def reachable_from_network(self) -> bool:
        return not is_loopback(self.policy.host)

    def _connect(self, client: viser.ClientHandle) -> None:
        if client.client_id in self.gate.refused:
            return  # closed by the access check; it never gets a tab
        session = ClientSession(self.shared, client)
        with self._lock:
            self.sessions[client.client_id] = session
        session.start()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()
            self.recent_stats.append({k: list(v) for k, v in session.monitor.stats.items()})

    def stop(self) -> None:
        with self._lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:
            s.close()
        self.shared.timelines.close()
        self.server.stop()
