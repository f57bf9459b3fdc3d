"""The viser server: the model, the recordings it was given, and one `ClientSession` per tab."""

from __future__ import annotations

import collections
import threading
from pathlib import Path

import cv2
import torch
import viser

from app.catalog import RecordingInfo, build_catalog
from app.lrucache import LruCache
from app.session import ClientSession
from app.shiftview import CurveStore


class Explorer:
    """The server: the model, the catalog of recordings, and a `ClientSession` per browser tab."""

    def __init__(
        self,
        paths: list[str | Path],
        model: torch.nn.Module,
        host: str = "127.0.0.1",
        port: int = 8080,
        model_label: str = "",
        verbose: bool = False,
        cache_mb: int = 512,
    ):
        self.model = model.eval()
        self.model_label = model_label
        # One thread per forward pass: each tab has its own render and curve workers, and a
        # PilotNet forward is tiny (27 M multiply-adds), so intra-op threads only contend.
        self._torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
        # The same for OpenCV, whose resizes and colour conversions would otherwise split each
        # call over the cores: 13.4 against 11.8 ms of CPU per frame, for no gain in time.
        self._cv2_threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        self.catalog: list[RecordingInfo] = build_catalog(paths)
        # Frames already read, analysed and composed, for every tab (6.4 MB a 960x540 frame).
        self.frame_cache = LruCache(cache_mb * 10**6)
        # Shift-test curves, computed once for all tabs (each new tab opens on the same frame).
        self.curve_store = CurveStore()
        self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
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
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{self.port}"

    def _connect(self, client: viser.ClientHandle) -> None:
        session = ClientSession(self, client)
        with self._lock:
            self.sessions[client.client_id] = session
        session.start()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()
            self.recent_stats.append({k: list(v) for k, v in session.stats.items()})

    def stop(self) -> None:
        with self._lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for s in sessions:
            s.close()
        self.server.stop()
        torch.set_num_threads(self._torch_threads)  # the process may go on (tests, `demo`)
        cv2.setNumThreads(self._cv2_threads)
