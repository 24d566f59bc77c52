"""A viser client of the 3D view without a browser: a websocket through the app's proxy, as a logged-in page
opens it, that says where its camera is (viser counts a client as connected from its first camera message)
and reads everything it is sent, so that the viewer builds its panel and its own scene.

    with ViewClient(base, session_token, viewer) as view:
        view.panel, view.scene      # the viewer's panel and scene for this client
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

import msgspec
import viser
from viser import _messages
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from backend.app.viewer_proxy import SESSION_COOKIE

PROTOCOL = f"viser-v{viser.__version__}"
SCENE_BUILT_S = 60.0  # a scene is Pepper's meshes twice; on a loaded 2-core machine this takes seconds


def _until(condition: Any, timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.05)
    return value


class ViewClient:
    def __init__(self, base: str, session_token: str, viewer: Any) -> None:
        self.base = base
        self.session_token = session_token
        self.viewer = viewer
        self.client_id: int | None = None
        self._socket: Any = None
        self._reader: threading.Thread | None = None

    def __enter__(self) -> ViewClient:
        before = set(self.viewer.server.get_clients())
        self._socket = connect(
            self.base.replace("http://", "ws://") + "/view",
            subprotocols=[PROTOCOL],  # type: ignore[list-item]
            origin=self.base,  # type: ignore[arg-type]
            additional_headers={"Cookie": f"{SESSION_COOKIE}={self.session_token}"},
            open_timeout=10.0,
            max_size=None,
        )
        camera = _messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(-1.6, -1.8, 1.9),
            fov=1.0,
            near=0.01,
            far=100.0,
            image_height=480,
            image_width=640,
            look_at=(0.6, 0.0, 0.6),
            up_direction=(0.0, 0.0, 1.0),
        )
        self._socket.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
        self._reader = threading.Thread(target=self._drain, name="view-client", daemon=True)
        self._reader.start()
        new = _until(lambda: set(self.viewer.server.get_clients()) - before, 15.0, "the view did not connect")
        (self.client_id,) = new
        _until(lambda: self.viewer.scene_of(self.client_id), SCENE_BUILT_S, "no scene for the view")
        return self

    def _drain(self) -> None:  # a socket nobody reads would stall viser's sends to it
        with contextlib.suppress(ConnectionClosed):
            while True:
                self._socket.recv()

    @property
    def panel(self) -> Any:
        return self.viewer.panel(self.client_id)

    @property
    def scene(self) -> Any:
        return self.viewer.scene_of(self.client_id)

    def __exit__(self, *exc_info: object) -> None:
        self._socket.close()
        if self._reader is not None:
            self._reader.join(timeout=5.0)
