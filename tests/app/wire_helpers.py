"""A websocket client that speaks viser's protocol as the browser's client does, so a tab can be
built and sent crafted messages without a browser."""

from __future__ import annotations

import threading

import browser_helpers
import msgspec
import viser
from viser import _messages
from websockets.sync.client import connect


class WireClient:
    """A viser client over a real websocket: it announces itself with a camera message (viser
    registers a client on its first one) and reads whatever the server sends."""

    def __init__(self, port: int, origin: str | None = None, path: str = "/"):
        self.ws = connect(
            f"ws://127.0.0.1:{port}{path}",
            subprotocols=[f"viser-v{viser.__version__}"],
            origin=origin if origin is not None else f"http://127.0.0.1:{port}",
            open_timeout=10,
        )
        self.received = 0
        self.closed = threading.Event()
        threading.Thread(target=self._drain, daemon=True).start()
        self.send(
            _messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(0.0, 0.0, 0.0),
                fov=1.0,
                near=0.01,
                far=100.0,
                image_height=600,
                image_width=800,
                look_at=(1.0, 0.0, 0.0),
                up_direction=(0.0, 0.0, 1.0),
            )
        )

    def _drain(self) -> None:
        try:
            while True:
                self.ws.recv()
                self.received += 1
        except Exception:
            self.closed.set()

    def send(self, message: _messages.Message) -> None:
        try:
            self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))
        except Exception:  # closed by the server (a refused client): `closed` tells
            pass

    def set_value(self, handle, value) -> None:
        """What a browser sends when the user moves `handle` to `value` (or a crafted one)."""
        self.send(_messages.GuiUpdateMessage(handle._impl.uuid, {"value": value}))

    def close(self) -> None:
        self.ws.close()


def wait_for(pred, timeout: float = 30.0, what: str = "condition"):
    """Poll `pred` (every 20 ms: no browser between) until it is truthy, or fail naming `what`."""
    return browser_helpers.wait_for(pred, timeout, what, every=0.02)


def close_and_join(session, timeout: float = 30.0) -> None:
    """Close a tab and wait for its background workers (shift curves, trust checks) to end, so
    that none is still inside OpenCV or torch when the test process exits."""
    session.close()
    for worker in (session.curves, getattr(session, "trust", None)):
        if worker is not None:
            assert worker.join(timeout), "a worker kept running after its tab closed"
