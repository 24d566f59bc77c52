"""The site across real network stacks: a router, two robots on the simulator and the console, each in its
own network namespace joined by veth pairs (backend/fleet/netns_site.py). Pulling a robot's cable mid-session
shows it unreachable at the console, its watchdog stops it, and its session is kept, marked `link_lost`.

Needs root (ip netns); skipped with the reason where namespaces cannot be made.
"""

from __future__ import annotations

import time

import httpx
import pytest

from backend.fleet import netns_site
from backend.planner.records import FailureCause, SessionStatus
from backend.sessions.store import SessionStore
from tests.support.served import wait_for

WHY_NOT = netns_site.available()  # None where namespaces, veth pairs and addresses can be made
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"no network namespaces here: {WHY_NOT}")


def test_a_robot_whose_cable_is_pulled_is_shown_unreachable_stops_and_keeps_its_session(tmp_path):
    with netns_site.NetnsSite(tmp_path, robots=("a", "b")) as site:
        headers = site.console_login()
        seen = wait_for(lambda: len(r := site.robots_seen(headers)) == 2 and all(x["reachable"] for x in r.values())
                        and r, 90.0)  # fmt: skip
        assert seen, f"the console did not see both robots:\n{site.logs()}"

        def post(path: str, body: dict | None = None) -> httpx.Response:
            return httpx.post(site.console_url + path, json=body or {}, headers=headers, timeout=30)

        # Robot a, commanded from the console in another network: its login, control, a session.
        assert post("/api/robots/a/login", {"token": site.tokens["a"], "name": "site"}).status_code == 200
        assert post("/api/robots/a/control").json()["you_control"] is True
        session = post("/api/robots/a/sessions", {"mode": "step"})
        assert session.status_code == 200, session.text
        session_id = session.json()["id"]
        assert not site.robot_get("a", "/api/state")["stopped"]

        t0 = time.monotonic()
        site.cut("a")
        gone = wait_for(lambda: not site.robots_seen(headers)["a"]["reachable"], 5.0, period_s=0.05)
        shown_s = time.monotonic() - t0
        assert gone and shown_s <= 2.0, f"robot a shown unreachable after {shown_s:.2f} s"
        assert site.robots_seen(headers)["b"]["reachable"], "robot b's link was not cut"
        state = httpx.get(f"{site.console_url}/api/robots/a/state", headers=headers, timeout=10).json()
        assert state["connected"] is False and "unreachable" in state["fault"]
        assert post("/api/robots/a/teleop/head", {"yaw_rad": 0.1, "pitch_rad": 0.0}).status_code == 503

        # Robot a's own watchdog stopped it, and its session is kept, marked.
        assert wait_for(lambda: site.robot_get("a", "/api/state")["stopped"], 10.0), "robot a did not stop"
        assert not site.robot_get("b", "/api/state")["stopped"]
        with SessionStore(site.store("a")) as store:
            record = wait_for(lambda: (r := store.get_session(session_id)).status != SessionStatus.RUNNING and r, 10)
            assert record.status == SessionStatus.STOPPED and record.cause == FailureCause.LINK_LOST
            assert [e.kind for e in store.events(session_id, kinds=["link_lost"])] == ["link_lost"]
            assert [e.kind for e in store.events(session_id, kinds=["session_started"])] == ["session_started"]

        # The e-stop still reaches robot b from the console, without b's login.
        stopped = post("/api/robots/b/estop")
        assert stopped.status_code == 200 and stopped.json()["stopped"] is True, stopped.text
        assert wait_for(lambda: site.robot_get("b", "/api/state")["stopped"], 10.0)
