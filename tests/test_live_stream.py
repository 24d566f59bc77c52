"""`/api/stream`: the page's one websocket, against the app served by uvicorn. Pushed at the robot's rates,
only to a live login from the app's own origin, closed when the login ends."""

from __future__ import annotations

import json
import struct
import time

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from backend.app.viewer_proxy import SESSION_COOKIE
from backend.config import Settings
from backend.mapping.world_map import MapSnapshot
from backend.served_app import create_app
from tests.support.served import serve_app

TOKEN = "stream-secret"


@pytest.fixture(scope="module")
def base():
    settings = Settings()
    settings = settings.model_copy(
        update={"app": settings.app.model_copy(update={"bus_enabled": False, "viewer_enabled": False})}
    )
    with serve_app(create_app(settings, token=TOKEN)) as url:
        yield url


def login(base: str, name: str) -> str:
    reply = httpx.post(f"{base}/api/login", json={"token": TOKEN, "name": name}, timeout=10)
    assert reply.status_code == 200, reply.text
    return reply.json()["session_token"]


def logout(base: str, token: str) -> None:
    httpx.post(f"{base}/api/logout", headers={"Authorization": f"Bearer {token}"}, timeout=10)


def stream(base: str, **headers: str):
    return connect(base.replace("http://", "ws://") + "/api/stream", additional_headers=headers, open_timeout=10)


def receive_until(socket, wanted: set[str], timeout_s: float = 10.0) -> dict:
    """Messages by topic (a frame under "frame": (header, jpeg)) until each wanted topic has come once."""
    got: dict = {}
    deadline = time.monotonic() + timeout_s
    while not wanted <= set(got) and time.monotonic() < deadline:
        message = socket.recv(timeout=timeout_s)
        if isinstance(message, bytes):
            (length,) = struct.unpack(">I", message[:4])
            got["frame"] = (json.loads(message[4 : 4 + length]), message[4 + length :])
        else:
            parsed = json.loads(message)
            got.setdefault(parsed["topic"], parsed["data"])
    return got


def test_a_login_gets_the_state_the_plan_the_map_and_camera_frames_pushed_at_their_rates(base):
    token = login(base, "ada")
    try:
        with stream(base, Authorization=f"Bearer {token}") as socket:
            got = receive_until(socket, {"state", "plan", "map", "frame"})
            assert {"state", "plan", "map", "frame"} <= set(got), set(got)
            assert got["state"]["connected"] is True and "joints_rad" in got["state"]
            assert MapSnapshot.model_validate(got["map"]).objects == []
            header, jpeg = got["frame"]
            assert jpeg[:2] == b"\xff\xd8" and header["camera"] in ("top", "bottom")
            counts = {"state": 0, "frame": 0}
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:
                message = socket.recv(timeout=5)
                topic = "frame" if isinstance(message, bytes) else json.loads(message)["topic"]
                counts[topic] = counts.get(topic, 0) + 1
                if topic == "frame":
                    (length,) = struct.unpack(">I", message[:4])
                    header = json.loads(message[4 : 4 + length])
            # Once the state feed has tied the robot's clock to the server's, frames carry their capture on it.
            assert header["captured_wall_s"] is not None and abs(header["captured_wall_s"] - time.time()) < 2.0
            settings = Settings().app
            assert counts["state"] >= 0.7 * 2.0 * settings.state_rate_hz, counts
            assert counts["frame"] >= 0.5 * 2.0 * settings.camera_rate_hz, counts
    finally:
        logout(base, token)


def test_without_a_live_login_the_stream_is_refused_before_it_opens(base):
    for headers in ({}, {"Authorization": "Bearer not-a-login"}):
        with pytest.raises(InvalidStatus) as refused:
            with stream(base, **headers):
                pass
        assert refused.value.response.status_code == 403


def test_a_live_login_from_another_origin_is_refused(base):
    token = login(base, "eve")
    try:
        with pytest.raises(InvalidStatus) as refused:
            with stream(base, Cookie=f"{SESSION_COOKIE}={token}", Origin="http://127.0.0.1:9999"):
                pass
        assert refused.value.response.status_code == 403
    finally:
        logout(base, token)


def test_logging_out_closes_the_stream_within_a_second(base):
    token = login(base, "bob")
    with stream(base, Authorization=f"Bearer {token}") as socket:
        receive_until(socket, {"state"})
        logout(base, token)
        t0 = time.monotonic()
        with pytest.raises(ConnectionClosed) as closed:
            while time.monotonic() - t0 < 5.0:
                socket.recv(timeout=5)
        assert time.monotonic() - t0 < 1.5
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008


def test_an_oversized_message_from_the_page_closes_the_stream(base):
    token = login(base, "mal")
    limit = Settings().app.max_websocket_message_bytes
    try:
        with stream(base, Authorization=f"Bearer {token}") as socket:
            socket.send(b"\0" * (limit + 1))
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    socket.recv(timeout=5)
            assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
    finally:
        logout(base, token)
