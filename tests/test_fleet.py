"""Several robots on one zenoh router, and a console that watches and commands them, all on loopback.

The router is zenoh's own (`pepper-grasp router`'s); each robot is the app on the simulated Pepper; the
console is the app without a robot. Everyone authenticates to the router, which lets each robot publish
under its own name only. (tests/test_fleet_netns.py runs the same across real network stacks.)
"""

from __future__ import annotations

import json
import time

import httpx
import pytest
import zenoh

from backend.app.bus.state_bus import StateBus
from backend.errors import BusConfigError, ViewerCommandError
from backend.fleet.console_app import create_console_app
from backend.fleet.router import Router, read_users, router_access_control
from backend.planner.records import FailureCause, SessionStatus
from backend.served_app import create_app
from backend.sessions.store import SessionStore
from tests.conftest import free_loopback_port
from tests.support import fleet
from tests.support.browser import STATUS_TIME, OperatorPage, chromium, chromium_available
from tests.support.fleet import member_settings, router_member, router_settings
from tests.support.served import serve_app, wait_for
from tests.support.view_client import ViewClient

HEAD = {"yaw_rad": 0.0, "pitch_rad": 0.0, "duration_s": 0.5}
TOKEN = {"a": "token-of-robot-a", "b": "token-of-robot-b", "console": "token-of-the-console"}
PASSWORD = {"robot-a": "password-of-robot-a", "robot-b": "password-of-robot-b", "console": "password-of-console"}


def write_users(folder) -> str:
    return fleet.write_users(folder, PASSWORD)


class Site:
    def __init__(self, router, robots, console, stores):
        self.router, self.robots, self.console, self.stores = router, robots, console, stores
        reply = httpx.post(f"{console}/api/login", json={"token": TOKEN["console"], "name": "ops"}, timeout=10)
        reply.raise_for_status()
        self.headers = {"Authorization": f"Bearer {reply.json()['session_token']}"}

    def get(self, path: str) -> httpx.Response:
        return httpx.get(self.console + path, headers=self.headers, timeout=20)

    def post(self, path: str, body: dict | None = None) -> httpx.Response:
        return httpx.post(self.console + path, json=body or {}, headers=self.headers, timeout=20)

    def robots_seen(self) -> dict[str, dict]:
        return {r["robot_id"]: r for r in self.get("/api/robots").json()["robots"]}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    folder = tmp_path_factory.mktemp("site")
    port = free_loopback_port()
    users = write_users(folder)
    with Router(router_settings(users, port)) as router:
        apps = {
            r: create_app(
                member_settings(port, r, PASSWORD[f"robot-{r}"], viewer=r == "a"),
                token=TOKEN[r],
                store=SessionStore(folder / f"store-{r}"),
            )
            for r in ("a", "b")
        }
        console = create_console_app(member_settings(port, None, PASSWORD["console"]), token=TOKEN["console"])
        with serve_app(apps["a"]) as a, serve_app(apps["b"]) as b, serve_app(console) as c:
            site = Site(router, {"a": (a, apps["a"]), "b": (b, apps["b"])}, c, None)
            assert wait_for(
                lambda: all(r.get("reachable") for r in site.robots_seen().values()) and len(site.robots_seen()) == 2,
                20.0,
            ), site.robots_seen()
            yield site


def test_the_console_lists_every_robot_the_router_joins_with_its_state_and_camera(site: Site):
    seen = site.robots_seen()
    assert set(seen) == {"a", "b"} and not any(r["local"] for r in seen.values())
    for robot_id in ("a", "b"):
        state = site.get(f"/api/robots/{robot_id}/state").json()
        assert state["connected"] is True and state["time_s"] > 0
        assert wait_for(lambda rid=robot_id: site.get(f"/api/robots/{rid}/camera/latest.jpg").status_code == 200, 10)
        jpeg = site.get(f"/api/robots/{robot_id}/camera/latest.jpg")
        assert jpeg.headers["content-type"] == "image/jpeg" and jpeg.content[:2] == b"\xff\xd8"
    assert site.get("/api/robots/nobody/state").status_code == 404
    assert site.get("/api/robots/a").json()["reachable"] is True and site.get("/api/robots/nobody").status_code == 404
    # The robot's own app lists itself, and the other robot through the router.
    own = httpx.get(site.robots["a"][0] + "/api/robots", headers=login_headers(site.robots["a"][0], "a"), timeout=10)
    assert {r["robot_id"]: r["local"] for r in own.json()["robots"]} == {"a": True, "b": False}


def login_headers(base: str, robot_id: str, name: str = "local") -> dict:
    reply = httpx.post(f"{base}/api/login", json={"token": TOKEN[robot_id], "name": name}, timeout=10)
    return {"Authorization": f"Bearer {reply.json()['session_token']}"}


def test_every_read_needs_the_consoles_login(site: Site):
    for path in ("/api/robots", "/api/robots/a/state", "/api/robots/a/camera/latest.jpg", "/api/robots/a/map"):
        assert httpx.get(site.console + path, timeout=10).status_code == 401
    assert httpx.post(site.console + "/api/robots/a/estop", timeout=10).status_code == 401
    wrong = httpx.post(f"{site.console}/api/login", json={"token": TOKEN["a"], "name": "x"}, timeout=10)
    assert wrong.status_code == 401  # a robot's token is not the console's
    # A page on another origin changes nothing, even with the console's login; an oversized body is refused.
    elsewhere = {**site.headers, "Origin": "http://evil.example"}
    assert httpx.post(f"{site.console}/api/robots/a/estop", headers=elsewhere, timeout=10).status_code == 403
    assert httpx.get(f"{site.console}/api/robots", headers=elsewhere, timeout=10).status_code == 403
    huge = httpx.post(f"{site.console}/api/robots/a/teleop/jog", content=b"{" + b" " * (2 << 20) + b"}",
                      headers={**site.headers, "Content-Type": "application/json"}, timeout=10)  # fmt: skip
    assert huge.status_code == 413
    assert not site.robots["a"][1].state.runtime.link.latest_state().stopped


def test_commanding_a_robot_needs_its_own_login_and_control_of_one_robot_at_a_time(site: Site):
    assert site.post("/api/robots/a/teleop/jog", {"vx_mps": 0.1}).status_code == 403
    refused = site.post("/api/robots/a/login", {"token": TOKEN["b"], "name": "ops"})
    assert refused.status_code == 403 and "wrong token" in refused.json()["detail"]
    assert site.post("/api/robots/a/login", {"token": TOKEN["a"], "name": "ops"}).json()["you"] == "ops"
    assert site.post("/api/robots/b/login", {"token": TOKEN["b"], "name": "ops"}).status_code == 200
    assert site.post("/api/robots/a/teleop/head", HEAD).status_code == 403  # watching until control
    assert site.post("/api/robots/a/control", {}).json()["you_control"] is True
    nan = httpx.post(
        f"{site.console}/api/robots/a/teleop/head",
        content=b'{"yaw_rad": NaN}',
        headers={**site.headers, "Content-Type": "application/json"},
        timeout=10,
    )
    assert nan.status_code == 422
    moved = site.post("/api/robots/a/teleop/head", {"yaw_rad": 0.3, "pitch_rad": 0.0, "duration_s": 0.5})
    assert moved.status_code == 200, moved.text
    runtime_a = site.robots["a"][1].state.runtime
    assert wait_for(lambda: abs(runtime_a.link.latest_state().joints_rad["HeadYaw"] - 0.3) < 0.05, 5.0)
    # Taking robot b releases robot a: one robot at a time.
    assert site.post("/api/robots/b/control", {}).json()["you_control"] is True
    assert site.get("/api/robots/a/control").json()["you_control"] is False
    assert site.post("/api/robots/a/teleop/head", HEAD).status_code == 403
    assert site.post("/api/robots/b/nonsense", {}).status_code == 404
    assert site.post("/api/robots/b/control", {}).json()["you_control"] is True
    site.post("/api/robots/b/logout")
    assert site.post("/api/robots/b/teleop/head", HEAD).status_code == 403


def test_any_console_stops_any_robot_without_its_login(site: Site):
    runtime_b = site.robots["b"][1].state.runtime
    reply = site.post("/api/robots/b/estop")
    assert reply.status_code == 200 and reply.json()["stopped"] is True
    assert wait_for(lambda: site.get("/api/robots/b/state").json()["stopped"], 5.0)
    assert runtime_b.link.latest_state().stopped
    runtime_b.safety.release_stop()


def test_a_robot_publishes_under_its_own_name_only_and_a_console_publishes_nothing(site: Site):
    port = int(site.router.locators[0].rsplit(":", 1)[1])

    def member(user: str) -> zenoh.Session:
        return router_member(port, user, PASSWORD[user])

    heard: list[bytes] = []
    with member("console") as listener, member("robot-a") as robot_a, member("console") as console:
        listener.declare_subscriber("pepper-grasp/**/forged", lambda s: heard.append(s.payload.to_bytes()))
        stolen: list[str] = []
        console.declare_queryable("pepper-grasp/b/cmd/*", lambda q: stolen.append(str(q.key_expr)))
        time.sleep(0.5)
        robot_a.put("pepper-grasp/b/forged", b"a as b")
        console.put("pepper-grasp/a/forged", b"console as a")
        robot_a.put("pepper-grasp/a/forged", b"a as a")
        assert wait_for(lambda: heard, 3.0) and heard == [b"a as a"]
        assert site.post("/api/robots/b/estop").status_code == 200  # reaches robot b, never the console's queryable
        assert stolen == []
    site.robots["b"][1].state.runtime.safety.release_stop()


def test_the_command_lines_refuse_a_console_without_a_router_and_a_bad_robot_name(capsys):
    from backend.cli import main

    assert main(["console"]) == 2
    assert "needs a router to join" in capsys.readouterr().err
    assert main(["serve", "--robot-id", "a/b"]) == 2  # a key chunk: no slash, no wildcard
    assert "robot_id" in capsys.readouterr().err


def test_the_routers_users_file_and_access_control(tmp_path):
    users = read_users(write_users(tmp_path))
    assert users.robots == ("a", "b")
    acl = router_access_control("pepper-grasp", users)
    assert acl["default_permission"] == "deny"
    own = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["id"].startswith("own-")}
    assert own == {"own-a": ["pepper-grasp/a/**"], "own-b": ["pepper-grasp/b/**"]}
    open_file = tmp_path / "open"
    open_file.write_text("console:password-of-console\n")
    open_file.chmod(0o644)
    with pytest.raises(BusConfigError, match="mode 600"):
        read_users(open_file)
    bad = tmp_path / "bad"
    bad.write_text("console:short\n")
    bad.chmod(0o600)
    with pytest.raises(BusConfigError, match="line 1"):
        read_users(bad)
    settings = router_settings(str(tmp_path / "users"), 7447)
    off_loopback = settings.router.model_copy(update={"listen": ("tcp/0.0.0.0:7447",)})
    with pytest.raises(BusConfigError, match="only tls/"):
        Router(settings.model_copy(update={"router": off_loopback}))


def test_each_3d_view_shows_the_robot_its_own_browser_picked_and_its_estop_stops_its_robots(site: Site):
    from backend.app.viewer import Viewer

    base_a, app_a = site.robots["a"]
    viewer = next(e for e in app_a.state.extras if isinstance(e, Viewer))
    runtime_a, runtime_b = app_a.state.runtime, site.robots["b"][1].state.runtime
    assert viewer.robot_choices() == ["a", "b"]
    tokens = [httpx.post(f"{base_a}/api/login", json={"token": TOKEN["a"], "name": n}, timeout=10).json()
              for n in ("view-watcher", "view-operator")]  # fmt: skip
    try:
        with (
            ViewClient(base_a, tokens[0]["session_token"], viewer) as watcher,
            ViewClient(base_a, tokens[1]["session_token"], viewer) as operator,
        ):
            assert watcher.panel.robot_id == operator.panel.robot_id == "a"
            watcher.panel.robot.value = "b"  # what the watcher's pick in the robot menu runs
            with pytest.raises(ViewerCommandError, match="no robot"):
                viewer.show_robot(watcher.client_id, "nobody")
            runtime_b.teleop.head(0.5, 0.0, 0.3)
            runtime_a.teleop.head(-0.4, 0.0, 0.3)
            head = lambda view: view.scene.joint_configuration()["HeadYaw"]  # noqa: E731
            assert wait_for(lambda: abs(head(watcher) - 0.5) < 0.02, 10.0), "b is not drawn for the watcher"
            assert wait_for(lambda: abs(head(operator) + 0.4) < 0.02, 10.0), "a is not drawn for the operator"
            time.sleep(0.5)
            assert (watcher.scene.robot_id, operator.scene.robot_id) == ("b", "a")
            assert operator.panel.robot_id == "a" and operator.panel.robot.value == "a"
            assert abs(head(operator) + 0.4) < 0.02  # the watcher's pick changed nothing in the operator's view

            # The operator's E-STOP stops the robot its view shows, this app's: not b.
            assert operator.panel.run("E-STOP", "login", operator.panel._estop).startswith("stopped")
            assert wait_for(lambda: runtime_a.link.latest_state().stopped, 3.0)
            assert not runtime_b.link.latest_state().stopped
            runtime_a.safety.release_stop()
            # The watcher's stops both: this app's robot, and b, on show.
            said = watcher.panel.run("E-STOP", "login", watcher.panel._estop)
            assert said is not None and said.startswith("a stopped") and said.endswith("b stopped"), said
            both = (runtime_a.link, runtime_b.link)
            assert wait_for(lambda: all(link.latest_state().stopped for link in both), 5.0)
            # Back to its own robot, the watcher's view draws a again.
            runtime_a.safety.release_stop()
            runtime_b.safety.release_stop()
            watcher.panel.robot.value = "a"
            runtime_a.teleop.head(-0.2, 0.0, 0.3)
            assert wait_for(lambda: watcher.scene.robot_id == "a" and abs(head(watcher) + 0.2) < 0.02, 10.0)
    finally:
        for runtime in (runtime_a, runtime_b):
            if runtime.link.latest_state().stopped:
                runtime.safety.release_stop()
            runtime.teleop.head(0.0, 0.0, 0.3)
        for token in tokens:
            app_a.state.desk.logout(token["session_token"])


@pytest.mark.skipif(not chromium_available(), reason="Debian's chromium is not installed")
def test_the_consoles_page_picks_a_robot_shows_its_state_and_logs_in_to_it(site: Site):
    with chromium() as driver:
        page = OperatorPage(driver, site.console)
        page.open()
        page.log_in("picker", TOKEN["console"])
        picker = page.wait_shown("robot-picker", 20.0)
        options = page.wait(lambda _: [o.get_attribute("value") for o in picker.find_elements("tag name", "option")]
                            if len(picker.find_elements("tag name", "option")) == 2 else None, 10.0)  # fmt: skip
        assert options == ["a", "b"]
        # The page shows robot a (the first): its state line, polled through /api/robots/a/state.
        page.wait(lambda _: STATUS_TIME.search(page.el("status").text), 20.0, "no state of robot a on the page")
        assert page.el("robot-login").is_displayed()
        driver.execute_script("const p = document.getElementById('robot-picker'); p.value = 'b'; p.onchange();")
        page.wait(lambda _: driver.execute_script("return window.pepperGrasp.robots.remote") == "b", 20.0)
        page.wait(lambda _: STATUS_TIME.search(page.el("status").text), 20.0, "no state of robot b on the page")
        field = page.wait_shown("robot-token")
        field.send_keys(TOKEN["b"])
        page.el("robot-login").find_element("tag name", "button").click()
        page.wait_toast("success", "Logged in to b", 10.0)
        status = driver.execute_script("return window.pepperGrasp.api.get('/api/control')")
        assert status["you"] == "picker" and status["you_control"] is False  # robot b's own control status


def test_a_robots_bus_access_reaches_its_own_keys_only_and_relays_nothing_to_the_other_robots(site: Site):
    """A watcher of robot a (GET /api/bus on a's app) asks about robot b and every robot: b hears none of it,
    and the watcher hears nothing of b, although a's app is joined to b's router."""
    base_a, app_a = site.robots["a"]
    runtime_a, runtime_b = app_a.state.runtime, site.robots["b"][1].state.runtime
    headers = login_headers(base_a, "a", "bus-watcher")
    access = httpx.get(f"{base_a}/api/bus", headers=headers, timeout=10).json()
    watcher = zenoh.open(zenoh.Config.from_json5(json.dumps(access["zenoh_config"])))
    heard: list[str] = []
    watcher.declare_subscriber("pepper-grasp/**", lambda sample: heard.append(str(sample.key_expr)))
    try:
        login = json.dumps({"session_token": None, "command": {"token": TOKEN["b"], "name": "spy"}})
        assert list(watcher.get("pepper-grasp/b/cmd/login", payload=login, timeout=2.0)) == []
        assert list(watcher.get("pepper-grasp/b/camera/**", timeout=1.0)) == []
        estop = json.dumps({"session_token": None, "command": {}})
        replies = list(watcher.get("pepper-grasp/*/cmd/estop", payload=estop, timeout=2.0))
        assert len(replies) == 1  # a's own face answers (a stop needs no login); nobody else hears it
        time.sleep(1.0)
        assert heard and all(key.startswith("pepper-grasp/a/") for key in heard), set(heard)
        assert runtime_a.link.latest_state().stopped and not runtime_b.link.latest_state().stopped
    finally:
        watcher.close()
        runtime_a.safety.release_stop()
        httpx.post(f"{base_a}/api/logout", headers=headers, timeout=10)


def test_a_robot_that_leaves_is_shown_unreachable_and_its_watchdog_stops_a_robot_that_loses_the_router(
    site: Site, tmp_path
):
    # Last in the module: it closes the router. First, robot b starts a session the cut must keep.
    base_b, app_b = site.robots["b"]
    headers = login_headers(base_b, "b")
    httpx.post(f"{base_b}/api/control", json={"takeover": True}, headers=headers, timeout=10).raise_for_status()
    session = httpx.post(f"{base_b}/api/sessions", json={"mode": "step"}, headers=headers, timeout=20).json()
    bus_b = next(e for e in app_b.state.extras if isinstance(e, StateBus))
    assert bus_b.router_links == 1
    t0 = time.monotonic()
    site.router.close()
    assert wait_for(lambda: not any(r["reachable"] for r in site.robots_seen().values()), 5.0)
    shown_s = time.monotonic() - t0
    assert shown_s < 2.0, f"shown unreachable {shown_s:.2f} s after the router went"
    state = site.get("/api/robots/b/state").json()
    assert state["connected"] is False and "unreachable" in state["fault"]
    assert wait_for(lambda: app_b.state.runtime.link.latest_state().stopped, 5.0), "robot b's watchdog did not stop it"
    assert bus_b.links_lost == 1
    store = app_b.state.runtime.store
    record = wait_for(lambda: (r := store.get_session(session["id"])).status != SessionStatus.RUNNING and r, 5.0)
    assert record.status == SessionStatus.STOPPED and record.cause == FailureCause.LINK_LOST
    assert [e.kind for e in store.events(session["id"], kinds=["link_lost"])] == ["link_lost"]
