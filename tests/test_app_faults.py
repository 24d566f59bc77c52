"""A robot link that drops shows as a fault, and the app keeps serving (a virtual Pepper over real libqi)."""

from __future__ import annotations

import os
import signal
import time

import pytest

pytest.importorskip("qi")

from fastapi.testclient import TestClient  # noqa: E402

from backend.config import Settings  # noqa: E402
from backend.served_app import create_app  # noqa: E402
from tests.support.served import LOOPBACK_URL  # noqa: E402

TOKEN = "fault-token"


@pytest.mark.slow
def test_a_dropped_robot_link_is_a_fault_on_the_state_and_the_app_keeps_serving():
    settings = Settings()
    settings = settings.model_copy(
        update={"app": settings.app.model_copy(update={"bus_enabled": False, "viewer_enabled": False})}
    )
    app = create_app(settings, robot="virtual", token=TOKEN)
    with TestClient(app, base_url=LOOPBACK_URL) as client:
        session_token = client.post("/api/login", json={"token": TOKEN}).json()["session_token"]
        headers = {"Authorization": f"Bearer {session_token}"}
        client.cookies.clear()
        assert client.post("/api/control", json={}, headers=headers).status_code == 200
        state = client.get("/api/state", headers=headers).json()
        assert state["connected"] and state["fault"] is None

        os.kill(app.state.runtime.virtual_process.pid, signal.SIGKILL)  # the robot goes away mid-session

        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            state = client.get("/api/state", headers=headers)
            if state.status_code == 200 and state.json()["fault"]:
                break
            time.sleep(0.2)
        assert state.status_code == 200, state.text
        assert not state.json()["connected"] and state.json()["fault"]
        assert client.get("/api/health").json()["fault"]
        assert client.get("/api/plan", headers=headers).status_code == 200  # still serving
        jog = client.post("/api/teleop/jog", json={"vx_mps": 0.1}, headers=headers)
        assert jog.status_code == 503 and jog.json()["detail"]
