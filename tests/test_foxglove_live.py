"""`serve --foxglove`: the live streams over the Foxglove WebSocket protocol, opened with a plain websocket
client. Nothing is advertised before login; after it, the channels are, and a subscription brings images."""

from __future__ import annotations

import json
import struct

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from backend.config import Settings
from backend.errors import BusConfigError
from backend.foxglove.live_server import CHANNELS, MAX_TICKETS_PER_LOGIN, SUBPROTOCOL, start_foxglove
from backend.served_app import create_app
from tests.support.served import serve_app

TOKEN = "foxglove-test-token"


@pytest.fixture(scope="module")
def served():
    settings = Settings()
    app_settings = settings.app.model_copy(
        update={"viewer_enabled": False, "bus_enabled": False, "foxglove_enabled": True, "foxglove_port": 0}
    )
    app = create_app(settings.model_copy(update={"app": app_settings}), token=TOKEN)
    with serve_app(app) as base:
        yield base, app


def login(base: str, name: str) -> dict:
    reply = httpx.post(f"{base}/api/login", json={"token": TOKEN, "name": name}, timeout=10)
    return {"Authorization": f"Bearer {reply.json()['session_token']}"}


def server_of(app):
    return next(e for e in app.state.extras if type(e).__name__ == "FoxgloveServer")


def test_without_a_login_the_handshake_is_refused_and_nothing_is_advertised(served):
    base, app = served
    server = server_of(app)
    for url in (f"ws://127.0.0.1:{server.port}/", f"ws://127.0.0.1:{server.port}/?ticket=forged"):
        with pytest.raises(InvalidStatus) as refused:
            connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5)
        assert refused.value.response.status_code == 401
    assert httpx.post(f"{base}/api/foxglove/ticket", timeout=10).status_code == 401


def test_after_login_the_channels_are_advertised_and_a_subscription_brings_images(served):
    base, app = served
    headers = login(base, "foxglove")
    ticket = httpx.post(f"{base}/api/foxglove/ticket", headers=headers, timeout=10).json()
    with connect(ticket["url"], subprotocols=[SUBPROTOCOL], open_timeout=5) as socket:
        assert socket.subprotocol == SUBPROTOCOL
        info = json.loads(socket.recv(timeout=5))
        assert info["op"] == "serverInfo" and info["capabilities"] == []
        advertised = json.loads(socket.recv(timeout=5))
        assert advertised["op"] == "advertise"
        channels = {c["topic"]: c for c in advertised["channels"]}
        assert set(channels) == {topic for topic, _ in CHANNELS.values()}
        image = channels["/camera/top/image"]
        assert image["schemaName"] == "foxglove.CompressedImage" and image["encoding"] == "json"
        assert json.loads(image["schema"])["properties"]["format"]["type"] == "string"
        socket.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": image["id"]},
                                                                     {"id": 8, "channelId": 999}]}))  # fmt: skip
        socket.send(json.dumps({"op": "publish"}))  # read-only: ignored
        frame = socket.recv(timeout=10)
        assert isinstance(frame, bytes)
        opcode, subscription, time_ns = struct.unpack_from("<BIQ", frame)
        assert (opcode, subscription) == (1, 7) and time_ns > 0
        message = json.loads(frame[13:])
        assert message["format"] == "jpeg" and message["frame_id"] == "camera_top"


def test_a_connection_ends_when_its_login_does(served):
    base, app = served
    headers = login(base, "leaving")
    ticket = httpx.post(f"{base}/api/foxglove/ticket", headers=headers, timeout=10).json()
    with connect(ticket["url"], subprotocols=[SUBPROTOCOL], open_timeout=5) as socket:
        socket.recv(timeout=5)
        httpx.post(f"{base}/api/logout", headers=headers, timeout=10)
        with pytest.raises(ConnectionClosed):  # closed by the server within its login check
            for _ in range(100):
                socket.recv(timeout=5)
    with pytest.raises(InvalidStatus):
        connect(ticket["url"], subprotocols=[SUBPROTOCOL], open_timeout=5)


def test_one_login_minting_tickets_ends_only_its_own_oldest(served):
    base, app = served
    server = server_of(app)
    first = httpx.post(f"{base}/api/foxglove/ticket", headers=login(base, "ticket keeper"), timeout=10).json()
    minter = login(base, "ticket minter")["Authorization"].removeprefix("Bearer ")
    minted = [server.ticket(minter) for _ in range(1000)]
    with connect(first["url"], subprotocols=[SUBPROTOCOL], open_timeout=5) as socket:
        assert json.loads(socket.recv(timeout=5))["op"] == "serverInfo"
    for live in minted[-MAX_TICKETS_PER_LOGIN:]:
        with connect(server.url(live), subprotocols=[SUBPROTOCOL], open_timeout=5) as socket:
            socket.recv(timeout=5)
    for gone in (minted[MAX_TICKETS_PER_LOGIN], minted[-MAX_TICKETS_PER_LOGIN - 1]):  # 9th oldest, 9th newest
        with pytest.raises(InvalidStatus) as refused:
            connect(server.url(gone), subprotocols=[SUBPROTOCOL], open_timeout=5)
        assert refused.value.response.status_code == 401


def test_the_foxglove_websocket_stays_on_loopback():
    settings = Settings()
    app_settings = settings.app.model_copy(update={"foxglove_enabled": True, "foxglove_host": "0.0.0.0"})
    with pytest.raises(BusConfigError, match="loopback"):
        start_foxglove(None, None, settings.model_copy(update={"app": app_settings}))
