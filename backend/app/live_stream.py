"""`/api/stream`: one websocket per page that pushes what the runtime produces, as it produces it.

The page would otherwise poll: a camera image every 200 ms, the state every 500 ms. Here the runtime's own
feeds are forwarded: state at `[app] state_rate_hz`, camera frames at `camera_rate_hz`, the plan, events and
the world map when they change. A slow browser is sent the newest of each, never a backlog: each topic keeps
only its latest message (events keep the last EVENT_BACKLOG) until the socket has sent the one before.

Messages, server to page:

- text: `{"topic": "state" | "plan" | "map" | "event" | "record" | "fault", "data": ...}` (the API's models
  as JSON; `record` is a phase or session record);
- binary: a camera frame, `<4-byte big-endian length of the header><header JSON><JPEG bytes>`, the header
  being `CameraFrameInfo` (with the planner's boxes) and `sent_wall_s`, the server's clock at sending.

Anything the page sends is read and dropped (commands go through the REST API); a message over
`[app] max_websocket_message_bytes` closes the socket (1009). Like the 3D view's socket, it is opened only
for a live login from the app's own origin, and closed (1008) within STREAM_LOGIN_WATCH_S once the login
ends.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import struct
import time
from collections import deque
from typing import Any

from fastapi import FastAPI
from pydantic import BaseModel
from starlette.websockets import WebSocket, WebSocketDisconnect

from backend.app.runtime import FramePacket
from backend.app.socket_race import CloseReason, first_to_end
from backend.app.viewer_proxy import credentials_of, message_size, origin_allowed
from backend.errors import PepperGraspError

log = logging.getLogger(__name__)

STREAM_PATH = "/api/stream"
STREAM_LOGIN_WATCH_S = 0.5
PLAN_REFRESH_TICKS = 2  # the plan is also sent every this many login checks
EVENT_BACKLOG = 200
LATEST_ONLY = ("state", "frame", "plan", "map", "fault")  # a newer one makes the older worthless


def frame_message(packet: FramePacket, sent_wall_s: float) -> bytes:
    header = packet.info.model_dump(mode="json")
    header["sent_wall_s"] = sent_wall_s
    encoded = json.dumps(header, separators=(",", ":")).encode()
    return struct.pack(">I", len(encoded)) + encoded + packet.jpeg


def text_message(topic: str, message: Any) -> str:
    data = message.model_dump(mode="json") if isinstance(message, BaseModel) else message
    return json.dumps({"topic": topic, "data": data}, separators=(",", ":"))


class _Mailbox:
    """What one socket has yet to send: the newest of each latest-only topic, and a bounded event backlog.
    Filled from the runtime's threads, emptied by the socket's coroutine."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._latest: dict[str, Any] = {}
        self._events: deque[tuple[str, Any]] = deque(maxlen=EVENT_BACKLOG)
        self._ready = asyncio.Event()

    def put(self, topic: str, message: Any) -> None:  # any thread
        def store() -> None:
            if topic in LATEST_ONLY:
                self._latest[topic] = message
            elif topic in ("event", "record"):
                self._events.append((topic, message))
            else:
                return
            self._ready.set()

        self._loop.call_soon_threadsafe(store)

    async def take(self) -> list[tuple[str, Any]]:
        await self._ready.wait()
        self._ready.clear()
        items = list(self._events) + list(self._latest.items())
        self._events.clear()
        self._latest.clear()
        return items


async def stream(socket: WebSocket) -> None:
    app = socket.app
    credentials = credentials_of(socket)
    if not origin_allowed(socket, credentials):
        log.warning("stream refused: from %s, not the app's own origin", socket.headers.get("origin"))
        await socket.close(code=1008)
        return
    desk = app.state.desk
    try:
        desk.who(credentials.session_token)
    except PepperGraspError:
        await socket.close(code=1008)
        return
    await socket.accept()
    runtime = app.state.runtime
    mailbox = _Mailbox(asyncio.get_running_loop())
    unsubscribe = runtime.subscribe(mailbox.put)
    # What the page needs before the first change: the plan, the map, the newest frame (the state comes
    # within a feed period).
    for topic, current in (("plan", runtime.plan), ("map", runtime.world_map)):
        with contextlib.suppress(Exception):
            mailbox.put(topic, current())
    if runtime.latest_frame() is not None:
        mailbox.put("frame", runtime.latest_frame())
    limit = runtime.settings.app.max_websocket_message_bytes

    async def send() -> tuple[int, str]:
        while True:
            for topic, message in await mailbox.take():
                if topic == "frame":
                    await socket.send_bytes(frame_message(message, time.time()))
                elif topic == "fault":
                    await socket.send_text(text_message("fault", {"fault": message}))
                elif topic == "state":  # the link's health with it, as GET /api/state gives it
                    fault = runtime.fault
                    state = message.model_copy(update={"fault": fault, "connected": fault is None})
                    await socket.send_text(text_message("state", state))
                else:
                    await socket.send_text(text_message(topic, message))

    async def receive() -> tuple[int, str]:
        while True:
            message = await socket.receive()
            if message["type"] == "websocket.disconnect":
                return 1000, ""
            if message_size(message) > limit:
                return 1009, "message too big"

    async def login_watch() -> tuple[int, str]:
        ticks = 0
        while True:
            await asyncio.sleep(STREAM_LOGIN_WATCH_S)
            if desk.peek(credentials.session_token) is None:
                return 1008, "the login ended"
            ticks += 1
            if ticks % PLAN_REFRESH_TICKS == 0:  # what changes without an event (a target set between phases)
                with contextlib.suppress(Exception):
                    mailbox.put("plan", await asyncio.to_thread(runtime.plan))

    close: CloseReason = (1000, "")
    try:
        close = await first_to_end((send, receive, login_watch), (WebSocketDisconnect, RuntimeError), "stream")
    finally:
        unsubscribe()
        with contextlib.suppress(Exception):
            await socket.close(code=close[0], reason=close[1])


def install_stream(app: FastAPI) -> None:
    app.add_api_websocket_route(STREAM_PATH, stream)
