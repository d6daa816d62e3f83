"""A minimal viser client for tests without a browser: it opens the websocket with viser's
version subprotocol, reports a camera (viser counts a client as connected after its first
camera message) and drains what the server sends, so the viewer creates a real per-client
session with real GUI and scene handles."""

from __future__ import annotations

import threading

import msgspec.msgpack
import viser
import websockets.sync.client
from viser._messages import ViewerCameraMessage


class FakeBrowser:
    def __init__(self, port: int):
        self.ws = websockets.sync.client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        )
        message = ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(0.0, 0.0, 10.0),
            fov=1.0,
            near=0.01,
            far=1000.0,
            image_height=720,
            image_width=1150,
            look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
        )
        self.ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))
        self.received = 0
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        try:
            while True:
                self.ws.recv()
                self.received += 1
        except Exception:  # noqa: BLE001 - closed
            pass

    def close(self) -> None:
        self.ws.close()
