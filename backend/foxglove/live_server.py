"""`serve --foxglove`: the running robot's streams over the Foxglove WebSocket protocol, read-only.

Foxglove opens `ws://HOST:PORT/?ticket=T` (subprotocol `foxglove.websocket.v1`). A ticket comes from
`POST /api/foxglove/ticket` (logged in) and lasts as long as that login: without one (or a bearer session
token in the Authorization header) the handshake is refused with 401, and a connection ends when its login
does. The server advertises its channels once the client is in, sends a subscribed channel's messages
as binary frames (opcode 1, subscription id, timestamp in ns, JSON), and takes nothing but subscribe and
unsubscribe: no publishing, no services, no parameters.

Channels: /camera/{top,bottom}/image (foxglove.CompressedImage), /camera/{top,bottom}/calibration
(foxglove.CameraCalibration), /tf (foxglove.FrameTransform), /map (foxglove.SceneUpdate), /state, /plan,
/detections (ours, as the API's JSON).
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import secrets
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from backend.app.live.feed import FramePacket, Topic
from backend.app.logins.control import ControlDesk
from backend.app.schemas import PlanInfo, RobotStateMessage
from backend.foxglove import schemas as fx
from backend.mapping.world_map import MapSnapshot
from backend.pepper import CAMERAS

log = logging.getLogger(__name__)
SUBPROTOCOL = "foxglove.websocket.v1"
MAX_CLIENT_MESSAGE_BYTES = 64 * 1024
MAX_SUBSCRIPTIONS = 64
QUEUE_MESSAGES = 32  # per client: a slow one loses its oldest messages, never slows the robot
LOGIN_CHECK_S = 1.0
# Per login: asking again and again drops that login's own oldest tickets, never another's. Logins are
# capped by the control desk, so all tickets together are bounded too.
MAX_TICKETS_PER_LOGIN = 8

# (topic, schema name) by channel id.
CHANNELS: dict[int, tuple[str, str]] = {
    1: ("/camera/top/image", "foxglove.CompressedImage"),
    2: ("/camera/bottom/image", "foxglove.CompressedImage"),
    3: ("/camera/top/calibration", "foxglove.CameraCalibration"),
    4: ("/camera/bottom/calibration", "foxglove.CameraCalibration"),
    5: ("/tf", "foxglove.FrameTransform"),
    6: ("/map", "foxglove.SceneUpdate"),
    7: ("/state", "pepper_grasp.RobotState"),
    8: ("/plan", "pepper_grasp.PlanInfo"),
    9: ("/detections", "pepper_grasp.Detections"),
}
CHANNEL_OF_TOPIC = {topic: cid for cid, (topic, _) in CHANNELS.items()}


def advertisement() -> dict[str, Any]:
    channels = []
    for cid, (topic, schema) in CHANNELS.items():
        body = fx.SCHEMAS.get(schema) or fx.our_schema(schema.removeprefix("pepper_grasp."))
        channels.append({"id": cid, "topic": topic, "encoding": "json", "schemaName": schema,
                         "schema": json.dumps(body), "schemaEncoding": "jsonschema"})  # fmt: skip
    return {"op": "advertise", "channels": channels}


Found = list[tuple[int, float, dict[str, Any]]]  # the runtime's news as (channel id, time s, Foxglove message)


def frame_messages(packet: FramePacket) -> Found:
    """A camera frame: its image, its calibration, its camera's pose on the base, and the planner's boxes."""
    info = packet.info
    camera = info.camera if info.camera in CAMERAS else None
    if camera is None:
        return []
    t = info.captured_wall_s or time.time()
    offset = 0 if camera == "top" else 1
    found = [
        (1 + offset, t, fx.compressed_image(t, camera, packet.jpeg)),
        (
            3 + offset,
            t,
            fx.camera_calibration(
                t, camera, info.width_px, info.height_px, info.fx_px, info.fy_px, info.cx_px, info.cy_px
            ),
        ),  # fmt: skip
        (5, t, fx.frame_transform(t, fx.BASE_FRAME, f"camera_{camera}", np.asarray(info.T_base_camera))),
    ]
    if info.detections:
        found.append((9, t, {"camera": camera, "detections": [d.model_dump(mode="json") for d in info.detections]}))
    return found


def state_messages(state: RobotStateMessage) -> Found:
    now = time.time()
    return [
        (7, now, state.model_dump(mode="json")),
        (5, now, fx.frame_transform(now, fx.ODOM_FRAME, fx.BASE_FRAME, fx.base_in_odom(state.base_odometry))),
    ]


def map_messages(snapshot: MapSnapshot) -> Found:
    now = time.time()
    return [(6, now, fx.map_scene(now, snapshot.model_dump(mode="json")))]


def plan_messages(plan: PlanInfo) -> Found:
    return [(8, time.time(), plan.model_dump(mode="json"))]


# What each topic of the runtime's feed becomes; the others have no channel.
CONVERTERS: dict[Topic, Callable[[Any], Found]] = {
    Topic.FRAME: frame_messages,
    Topic.STATE: state_messages,
    Topic.MAP: map_messages,
    Topic.PLAN: plan_messages,
}


@dataclass(eq=False)  # one per connection, kept in a set by identity
class _Client:
    connection: ServerConnection
    session_token: str
    queue: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(QUEUE_MESSAGES))
    subscriptions: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id


class FoxgloveServer:
    def __init__(self, runtime: Any, desk: ControlDesk, host: str, port: int) -> None:
        self.runtime, self.desk = runtime, desk
        self._tickets: dict[str, str] = {}  # ticket -> the session token of the login it was made for
        self._tickets_of: dict[str, deque[str]] = {}  # session token -> its tickets, oldest first
        self._clients: set[_Client] = set()
        self._lock = threading.Lock()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._server: Server | None = None
        self._thread = threading.Thread(target=self._run, args=(host, port), name="foxglove", daemon=True)
        self._thread.start()
        if not self._ready.wait(10.0) or self._server is None:
            raise RuntimeError(f"the Foxglove server could not listen on {host}:{port}")
        self.host, self.port = host, self._server.sockets[0].getsockname()[1]
        self._unsubscribe = runtime.feed.subscribe_each(
            {topic: functools.partial(self._on_runtime, topic, convert) for topic, convert in CONVERTERS.items()}
        )
        log.info("Foxglove WebSocket on ws://%s:%d/", self.host, self.port)

    # -- tickets ---------------------------------------------------------------------------------

    def ticket(self, session_token: str) -> str:
        """A new ticket for this login; beyond MAX_TICKETS_PER_LOGIN, its own oldest one ends."""
        ticket = secrets.token_urlsafe(24)
        with self._lock:
            self._forget_ended_logins()
            mine = self._tickets_of.setdefault(session_token, deque())
            mine.append(ticket)
            self._tickets[ticket] = session_token
            while len(mine) > MAX_TICKETS_PER_LOGIN:
                del self._tickets[mine.popleft()]
        return ticket

    def _forget_ended_logins(self) -> None:
        """Drops the tickets of every login that has ended (the caller holds the lock)."""
        for token in [s for s in self._tickets_of if self.desk.peek(s) is None]:
            for ticket in self._tickets_of.pop(token):
                del self._tickets[ticket]

    def url(self, ticket: str) -> str:
        return f"ws://{self.host}:{self.port}/?ticket={ticket}"

    def _login_of(self, request: Request) -> str | None:
        """The session token behind the handshake's ticket (or bearer token), while its login lives."""
        ticket = (parse_qs(urlsplit(request.path).query).get("ticket") or [""])[0]
        with self._lock:
            token = self._tickets.get(ticket)
        if token is None:
            authorization = request.headers.get("Authorization", "")
            token = authorization[7:] if authorization.startswith("Bearer ") else None
        return token if token and self.desk.peek(token) is not None else None

    # -- the server --------------------------------------------------------------------------------

    def _run(self, host: str, port: int) -> None:
        asyncio.set_event_loop(self._loop)

        def refuse(connection: ServerConnection, request: Request) -> Response | None:
            if self._login_of(request) is None:
                body = b"log in first: POST /api/foxglove/ticket gives a URL with a ticket\n"
                return Response(401, "Unauthorized", Headers([("Content-Type", "text/plain")]), body)
            return None

        async def start() -> None:
            self._server = await serve(
                self._handle, host, port, subprotocols=[SUBPROTOCOL], process_request=refuse,
                max_size=MAX_CLIENT_MESSAGE_BYTES, ping_interval=20,
            )  # fmt: skip
            self._ready.set()

        try:
            self._loop.run_until_complete(start())
        except OSError:
            log.exception("Foxglove server: cannot listen")
            self._ready.set()
            return
        self._loop.run_forever()

    async def _handle(self, connection: ServerConnection) -> None:
        token = self._login_of(connection.request)
        if token is None or connection.subprotocol != SUBPROTOCOL:
            await connection.close(1008, f"log in, and speak {SUBPROTOCOL}")
            return
        client = _Client(connection, token)
        info = {"op": "serverInfo", "name": "pepper-grasp", "capabilities": [], "supportedEncodings": [],
                "metadata": {}, "sessionId": str(id(self))}  # fmt: skip
        await connection.send(json.dumps(info))
        await connection.send(json.dumps(advertisement()))
        with self._lock:
            self._clients.add(client)
        sender = asyncio.create_task(self._send_loop(client))
        watchdog = asyncio.create_task(self._login_watch(client))
        try:
            async for raw in connection:
                self._on_client_message(client, raw)
        except Exception:  # a dropped connection ends here
            pass
        finally:
            with self._lock:
                self._clients.discard(client)
            sender.cancel()
            watchdog.cancel()

    def _on_client_message(self, client: _Client, raw: str | bytes) -> None:
        if not isinstance(raw, str):
            return  # binary ops are publishing and services: read-only here
        try:
            message = json.loads(raw)
        except ValueError:
            return
        if not isinstance(message, dict):
            return
        if message.get("op") == "subscribe":
            for item in message.get("subscriptions", [])[:MAX_SUBSCRIPTIONS]:
                if not isinstance(item, dict):
                    continue
                sid, cid = item.get("id"), item.get("channelId")
                if isinstance(sid, int) and 0 <= sid < 2**32 and cid in CHANNELS:
                    if sid in client.subscriptions or len(client.subscriptions) < MAX_SUBSCRIPTIONS:
                        client.subscriptions[sid] = cid
        elif message.get("op") == "unsubscribe":
            for sid in message.get("subscriptionIds", []):
                client.subscriptions.pop(sid, None) if isinstance(sid, int) else None

    async def _login_watch(self, client: _Client) -> None:
        while True:
            await asyncio.sleep(LOGIN_CHECK_S)
            if self.desk.peek(client.session_token) is None:
                await client.connection.close(1008, "the login ended")
                return

    async def _send_loop(self, client: _Client) -> None:
        while True:
            channel, time_s, payload = await client.queue.get()
            for sid, cid in list(client.subscriptions.items()):
                if cid == channel:
                    header = struct.pack("<BIQ", 1, sid, max(0, int(time_s * 1e9)))
                    await client.connection.send(header + payload)

    # -- the runtime's news ----------------------------------------------------------------------

    def _on_runtime(self, topic: Topic, convert: Callable[[Any], Found], message: Any) -> None:
        with self._lock:
            clients = list(self._clients)
        wanted = {cid for c in clients for cid in c.subscriptions.values()}
        if not wanted:
            return
        try:
            found = [(cid, t, m) for cid, t, m in convert(message) if cid in wanted]
        except Exception:
            log.exception("Foxglove server: converting %s failed", topic)
            return
        for cid, time_s, body in found:
            payload = json.dumps(body, allow_nan=False, separators=(",", ":")).encode()
            for client in clients:
                if cid in client.subscriptions.values():
                    self._loop.call_soon_threadsafe(self._offer, client, (cid, time_s, payload))

    @staticmethod
    def _offer(client: _Client, item: tuple[int, float, bytes]) -> None:
        if client.queue.full():  # the oldest goes: a viewer wants the newest
            client.queue.get_nowait()
        client.queue.put_nowait(item)

    def describe(self) -> dict:
        return {"url": f"ws://{self.host}:{self.port}/", "clients": len(self._clients)}

    def close(self) -> None:
        self._unsubscribe()

        async def stop() -> None:
            if self._server is not None:
                self._server.close()
                await self._server.wait_closed()

        try:
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(timeout=10)
        except Exception:
            log.debug("Foxglove server: closing failed", exc_info=True)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)


def start_foxglove(app: Any, runtime: Any, settings: Any) -> FoxgloveServer | None:
    """The server's starter (`serve --foxglove`, `[app] foxglove_enabled`)."""
    if not settings.app.foxglove_enabled:
        return None
    from backend.app.guard import is_loopback

    if not is_loopback(settings.app.foxglove_host.strip("[]").lower()):
        from backend.errors import BusConfigError

        raise BusConfigError(
            f"[app] foxglove_host {settings.app.foxglove_host!r}: the Foxglove WebSocket is plain ws:// and stays on "
            "loopback (reach it from another machine through an SSH tunnel)"
        )
    return FoxgloveServer(runtime, app.state.desk, settings.app.foxglove_host, settings.app.foxglove_port)
