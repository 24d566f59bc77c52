"""The app's doors, tried as an attacker would, against the real server (uvicorn on loopback):

a foreign Host (DNS rebinding), requests from pages of other origins (a form on another loopback port in
headless Chromium), path traversal into the session store, non-physical settings, oversized bodies,
logins that never end, shared names, readable store files, a password on the command line, and a jog
whose client vanished while the robot's state could not be read.
"""

from __future__ import annotations

import http.server
import os
import socket
import stat
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

pytest.importorskip("fastapi")

from fastapi import FastAPI  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402

from backend.app.guard import RequestGuard, host_name  # noqa: E402
from backend.app.logins.control import ControlDesk  # noqa: E402
from backend.benchmarks.serve_bench import TOKEN  # noqa: E402  (the browser helpers log in with it)
from backend.config import Settings  # noqa: E402
from backend.errors import (  # noqa: E402
    AuthError,
    NameTakenError,
    PasswordSourceError,  # noqa: E402
    RobotError,  # noqa: E402
)
from backend.paths import file_inside  # noqa: E402
from backend.robot_password import PASSWORD_ENV, robot_password  # noqa: E402
from backend.served_app import create_app  # noqa: E402
from backend.sessions.store import SessionStore  # noqa: E402
from tests.support.served import serve_app, wait_for  # noqa: E402

FOREIGN_ORIGIN = "http://127.0.0.1:9"  # another port of the same machine: the same "site" for cookies
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> SessionStore:
    with SessionStore(tmp_path_factory.mktemp("store")) as store:
        yield store


@pytest.fixture(scope="module")
def served(store):
    """(base URL, app): the simulated Pepper three times faster than the clock; no bus, no 3D view."""
    settings = Settings()
    settings = settings.model_copy(
        update={
            "sim": settings.sim.model_copy(update={"realtime_factor": 3.0}),
            "app": settings.app.model_copy(update={"bus_enabled": False, "viewer_enabled": False}),
        }
    )
    app = create_app(settings, token=TOKEN, store=store)
    with serve_app(app) as base:
        yield base, app


@pytest.fixture
def base(served) -> str:
    return served[0]


@pytest.fixture
def app(served):
    return served[1]


class Operator:
    """A logged-in operator's session token, used as the browser's cookie or a script's bearer token."""

    def __init__(self, base: str, name: str) -> None:
        reply = httpx.post(f"{base}/api/login", json={"token": TOKEN, "name": name}, timeout=10.0)
        assert reply.status_code == 200, reply.text
        self.base = base
        self.token = reply.json()["session_token"]
        self.bearer = {"Authorization": f"Bearer {self.token}"}
        self.cookies = {"pepper_grasp_session": self.token}

    def take_control(self) -> None:
        reply = httpx.post(f"{self.base}/api/control", json={"takeover": True}, headers=self.bearer, timeout=10.0)
        assert reply.status_code == 200, reply.text

    def logout(self) -> None:
        httpx.post(f"{self.base}/api/logout", headers=self.bearer, timeout=10.0)


@pytest.fixture
def operator(base):
    made: list[Operator] = []

    def make(name: str) -> Operator:
        made.append(Operator(base, name))
        return made[-1]

    yield make
    for one in made:
        one.logout()


def raw_request(base: str, request_line: str, headers: dict[str, str] | None = None) -> tuple[int, bytes]:
    """Send a request line exactly as written (no client normalises its path), with the given headers."""
    host, port = base.removeprefix("http://").split(":")
    lines = [request_line, *(f"{k}: {v}" for k, v in (headers or {}).items()), "Connection: close", "", ""]
    with socket.create_connection((host, int(port)), timeout=10.0) as sock:
        sock.sendall("\r\n".join(lines).encode("latin-1"))
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), body


# -- Host ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("path", ["/", "/api/health", "/api/state", "/control.html"])
@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "127.0.0.1.evil.example", "10.1.2.3"])
def test_a_foreign_host_header_gets_421_everywhere(base, path, host):
    reply = httpx.get(base + path, headers={"Host": host}, timeout=10.0)
    assert reply.status_code == 421
    assert "allowed_hosts" in reply.json()["detail"]


def test_a_request_without_a_host_or_with_a_malformed_one_is_400(base):
    assert raw_request(base, "GET /api/health HTTP/1.0")[0] == 400
    assert raw_request(base, "GET /api/health HTTP/1.1", {"Host": "a b@c"})[0] == 400


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "[::1]:8000", "127.0.0.2:80", "LOCALHOST:1"])
def test_loopback_names_are_answered(base, host):
    assert httpx.get(base + "/api/health", headers={"Host": host}, timeout=10.0).status_code == 200


def _guarded(**options) -> TestClient:
    inner = FastAPI()

    @inner.api_route("/api/echo", methods=["GET", "POST"])
    async def echo(request: dict | None = None) -> dict:
        return {"ok": True}

    return TestClient(RequestGuard(inner, **options), base_url="http://robot-pc.lan:8000")


def test_allowed_hosts_add_names_and_nothing_else():
    assert _guarded(allowed_hosts=["robot-pc.lan"]).get("/api/echo").status_code == 200
    assert _guarded(allowed_hosts=["other.lan"]).get("/api/echo").status_code == 421


@pytest.mark.parametrize(
    ("header", "name"),
    [("127.0.0.1:8000", "127.0.0.1"), ("[::1]:80", "::1"), ("Robot.LAN", "robot.lan"), ("a@b", None), ("x:y", None)],
)
def test_the_host_header_is_read_as_a_name_and_a_port(header, name):
    assert host_name(header) == name


# -- requests from other origins -------------------------------------------------------------


STATE_CHANGING = [
    ("POST", "/api/estop/release", None),
    ("POST", "/api/session/autonomous", None),
    ("POST", "/api/session/resume", None),
    ("POST", "/api/session/pause", None),
    ("POST", "/api/session/take-over", None),
    ("POST", "/api/session/stop", None),
    ("POST", "/api/control", {"takeover": True}),
    ("DELETE", "/api/control", None),
    ("POST", "/api/teleop/jog", {"vx_mps": 0.1, "vy_mps": 0.0, "wz_rad_s": 0.0}),
    ("PATCH", "/api/config", {"section": "grasp", "values": {"phase_timeout_s": 5.0}}),
    ("POST", "/api/logout", None),
    ("POST", "/api/login", {"token": TOKEN, "name": "forged"}),
]


@pytest.mark.parametrize(("method", "path", "body"), STATE_CHANGING)
@pytest.mark.parametrize(
    "browser_headers",
    [{"Origin": FOREIGN_ORIGIN}, {"Origin": "null"}, {"Sec-Fetch-Site": "same-site"}, {"Sec-Fetch-Site": "cross-site"}],
)
def test_a_state_changing_request_from_another_origin_is_403_with_the_login_cookie(
    base, app, operator, method, path, body, browser_headers
):
    victim = operator("victim")
    victim.take_control()
    app.state.runtime.safety.estop()
    reply = httpx.request(method, base + path, json=body, cookies=victim.cookies, headers=browser_headers, timeout=10.0)
    assert reply.status_code == 403, reply.text
    assert app.state.runtime.adapter.state().stopped, "the e-stop must stay pressed"
    assert app.state.desk.peek(victim.token) is not None, "the victim is still logged in"
    assert app.state.desk.controller().name == "victim"
    assert app.state.runtime.settings.grasp.phase_timeout_s != 5.0


def test_reads_of_the_api_from_another_origin_are_refused_too(base, operator):
    victim = operator("reader")
    for path in ("/api/state", "/api/camera/latest.jpg", "/api/config"):
        reply = httpx.get(base + path, cookies=victim.cookies, headers={"Sec-Fetch-Site": "cross-site"}, timeout=10.0)
        assert reply.status_code == 403, path


def test_the_apps_own_page_and_scripts_keep_working(base, app, operator):
    me = operator("scripted")
    me.take_control()
    app.state.runtime.safety.estop()
    own = {"Origin": base, "Sec-Fetch-Site": "same-origin"}
    reply = httpx.post(base + "/api/estop/release", cookies=me.cookies, headers=own, timeout=10.0)
    assert reply.status_code == 200, reply.text
    app.state.runtime.safety.estop()
    assert httpx.post(base + "/api/estop/release", headers=me.bearer, timeout=10.0).status_code == 200
    assert not app.state.runtime.adapter.state().stopped


def test_every_reply_refuses_to_be_framed_by_another_site(base):
    reply = httpx.get(base + "/", timeout=10.0)
    assert reply.headers["x-frame-options"] == "SAMEORIGIN"
    assert "frame-ancestors 'self'" in reply.headers["content-security-policy"]
    assert reply.headers["x-content-type-options"] == "nosniff"


@pytest.fixture
def foreign_page():
    """A page on another loopback port that, once loaded, submits a form and sends fetches to the app."""
    pages: dict[str, bytes] = {}

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            body = pages.get(self.path, b"")
            self.send_response(200 if body else 404)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", pages
    finally:
        server.shutdown()
        server.server_close()


@pytest.mark.slow
@pytest.mark.skipif(not (CHROMIUM.exists() and CHROMEDRIVER.exists()), reason="Debian's chromium is not installed")
def test_a_page_on_another_loopback_port_cannot_release_the_estop_of_a_logged_in_operator(base, app, foreign_page):
    from tests.support.browser import OperatorPage, chromium

    evil, pages = foreign_page
    pages["/attack.html"] = f"""<!doctype html><html><body>
        <iframe name="sink" style="display:none"></iframe>
        <form id="f" method="POST" action="{base}/api/estop/release" target="sink"></form>
        <script>
          fetch("{base}/api/session/autonomous", {{method: "POST", credentials: "include", mode: "no-cors"}});
          fetch("{base}/api/estop/release", {{method: "POST", credentials: "include", mode: "no-cors"}})
            .finally(() => {{ document.getElementById("f").submit(); document.title = "sent"; }});
        </script></body></html>""".encode()
    with chromium() as driver:
        page = OperatorPage(driver, base)
        page.in_control("victim-browser")
        assert page.fetch("POST", "/api/estop")["status"] == 200
        assert app.state.runtime.adapter.state().stopped
        driver.get(evil + "/attack.html")
        wait_for(lambda: driver.title == "sent", 10.0)
        time.sleep(1.0)  # the form's POST has been answered by now
        assert app.state.runtime.adapter.state().stopped, "a page of another origin released the e-stop"
        driver.get(base + "/")  # the operator's own page still can
        assert page.fetch("POST", "/api/estop/release")["status"] == 200
        assert not app.state.runtime.adapter.state().stopped
        page.fetch("POST", "/api/logout")


# -- paths --------------------------------------------------------------------------------------


@pytest.fixture
def stored_frame(store):
    from backend.planner.records import RunMode, SessionRecord, SessionStatus

    session = SessionRecord(
        id="20261217-101010-abcdef",
        status=SessionStatus.SUCCEEDED,
        mode=RunMode.STEP,
        robot="sim",
        started_wall_s=time.time(),
    )
    try:
        store.create_session(session)
    except Exception:  # made by an earlier test of this module
        pass
    path = store.save_frame(session.id, "look", np.zeros((8, 8, 3), dtype=np.uint8), 0.0)
    return session.id, path


@pytest.mark.parametrize(
    "target",
    [
        "/api/sessions/%2e%2e/frames/sessions.sqlite3",
        "/api/sessions/../frames/sessions.sqlite3",
        "/api/sessions/%2E%2E/frames/sessions.sqlite3-wal",
        "/api/sessions/20261217-101010-abcdef/frames/..%2f..%2fsessions.sqlite3",
        "/api/sessions/20261217-101010-abcdef/frames/%2e%2e",
        "/api/sessions/.hidden/frames/x.jpg",
        "/api/reports/..%2fsessions%2fsessions.sqlite3",
        "/api/reports/%2e%2e",
    ],
)
def test_traversal_out_of_the_store_is_404(base, operator, stored_frame, target):
    me = operator("traveller")
    status, body = raw_request(
        base, f"GET {target} HTTP/1.1", {"Host": "127.0.0.1", "Cookie": f"pepper_grasp_session={me.token}"}
    )
    assert status == 404, body[:200]
    assert b"SQLite format" not in body


def test_a_stored_frame_is_served_and_a_symlink_out_of_its_folder_is_not(base, operator, stored_frame, tmp_path):
    me = operator("replayer")
    session_id, path = stored_frame
    reply = httpx.get(f"{base}/api/sessions/{session_id}/frames/{path.name}", headers=me.bearer, timeout=10.0)
    assert reply.status_code == 200 and reply.content[:2] == b"\xff\xd8"
    secret = tmp_path / "secret.jpg"
    secret.write_bytes(b"\xff\xd8 not yours")
    (path.parent / "9999_link.jpg").symlink_to(secret)
    reply = httpx.get(f"{base}/api/sessions/{session_id}/frames/9999_link.jpg", headers=me.bearer, timeout=10.0)
    assert reply.status_code == 404


def test_a_symlink_in_the_reports_folder_is_neither_listed_nor_served(base, operator, tmp_path, monkeypatch):
    monkeypatch.setenv("PEPPER_GRASP_CACHE", str(tmp_path / "cache"))
    from backend.app.stored_files import reports_dir

    folder = reports_dir()
    (folder / "bench.html").write_text("<p>figures</p>")
    outside = tmp_path / "private.json"
    outside.write_text('{"secret": 1}')
    (folder / "leak.json").symlink_to(outside)
    me = operator("reports")
    names = [r["name"] for r in httpx.get(base + "/api/reports", headers=me.bearer, timeout=10.0).json()]
    assert names == ["bench.html"]
    assert httpx.get(base + "/api/reports/bench.html", headers=me.bearer, timeout=10.0).status_code == 200
    assert httpx.get(base + "/api/reports/leak.json", headers=me.bearer, timeout=10.0).status_code == 404


def test_file_inside_refuses_every_way_out(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "a.jpg").write_bytes(b"x")
    (tmp_path / "out.jpg").write_bytes(b"x")
    assert file_inside(tmp_path / "in", "a.jpg") == (tmp_path / "in" / "a.jpg").resolve()
    for parts in (("..", "out.jpg"), ("/etc/passwd",), ("missing.jpg",), (".",)):
        assert file_inside(tmp_path / "in", *parts) is None, parts


# -- values --------------------------------------------------------------------------------------


@pytest.mark.parametrize("raw", ["NaN", "Infinity", "-Infinity", "1e308", "1e400"])
@pytest.mark.parametrize(
    ("section", "field"),
    [
        ("grasp", "phase_timeout_s"),
        ("grasp", "session_timeout_s"),
        ("grasp", "head_scan_yaws_rad"),
        ("app", "jog_deadman_s"),
    ],
)
def test_a_non_physical_setting_is_422_and_changes_nothing(base, app, operator, raw, section, field):
    me = operator("tuner")
    me.take_control()
    before = app.state.runtime.settings
    value = f"[{raw}]" if field == "head_scan_yaws_rad" else raw
    body = f'{{"section": "{section}", "values": {{"{field}": {value}}}}}'
    reply = httpx.patch(
        base + "/api/config",
        content=body.encode(),
        headers={**me.bearer, "Content-Type": "application/json"},
        timeout=10.0,
    )
    assert reply.status_code == 422, reply.text
    assert app.state.runtime.settings == before


def test_settings_fixed_at_start_cannot_be_changed_through_the_api(base, app, operator):
    me = operator("widener")
    me.take_control()
    for values in ({"allowed_hosts": ["evil.example"]}, {"max_body_bytes": 10**8}, {"token": "mine"}):
        reply = httpx.patch(base + "/api/config", json={"section": "app", "values": values}, headers=me.bearer)
        assert reply.status_code == 422, values
    assert app.state.runtime.settings.app.allowed_hosts == ()


def test_every_settings_number_has_finite_bounds_and_every_list_and_string_a_length_limit():
    """A spec of the settings model itself: nothing numeric is open-ended, nothing unbounded in length."""
    import annotated_types

    unbounded: list[str] = []

    def check(where: str, annotation, metadata) -> None:
        kinds = {type(m) for m in metadata}
        if annotation in (int, float):
            low = kinds & {annotated_types.Ge, annotated_types.Gt}
            high = kinds & {annotated_types.Le, annotated_types.Lt}
            if not (low and high):
                unbounded.append(where)
        elif annotation is str and annotated_types.MaxLen not in kinds:
            unbounded.append(where)
        elif getattr(annotation, "__origin__", None) is tuple:
            if annotated_types.MaxLen not in kinds:
                unbounded.append(where)
            item = annotation.__args__[0]
            if getattr(item, "__metadata__", None) is not None:
                inner = [m for meta in item.__metadata__ for m in getattr(meta, "metadata", [meta])]
                check(where + "[]", item.__origin__, inner)
            elif item in (int, float, str):
                unbounded.append(where + "[]")

    for section_name, section in Settings():
        for name, info in type(section).model_fields.items():
            check(f"{section_name}.{name}", info.annotation, info.metadata)
    assert not unbounded, unbounded


# -- sizes --------------------------------------------------------------------------------------


def test_a_body_over_the_limit_is_413_before_it_is_read(base):
    started = time.perf_counter()
    reply = httpx.post(
        base + "/api/login",
        content=b"{" + b" " * (2 * 1024 * 1024) + b"}",
        headers={"Content-Type": "application/json"},
        timeout=10.0,
    )
    assert reply.status_code == 413
    assert time.perf_counter() - started < 2.0


def test_a_chunked_body_is_cut_off_at_the_limit(base):
    def chunks():
        for _ in range(64):
            yield b" " * 65536

    reply = httpx.post(base + "/api/login", content=chunks(), headers={"Content-Type": "application/json"})
    assert reply.status_code == 413


# -- logins ------------------------------------------------------------------------------------


def test_logout_ends_the_token_and_its_control_at_once(base, app, operator):
    me = operator("leaving")
    me.take_control()
    assert httpx.post(base + "/api/logout", headers=me.bearer).json() == {"logged_out": "leaving"}
    assert httpx.get(base + "/api/state", headers=me.bearer).status_code == 401
    assert app.state.desk.controller() is None


@pytest.mark.parametrize("name", [" ", "   ", "\t"])
def test_a_blank_name_is_422(base, name):
    assert httpx.post(base + "/api/login", json={"token": TOKEN, "name": name}).status_code == 422


def test_a_name_in_use_is_409_unless_the_same_browser_logs_in_again(base, operator):
    first = operator("bea")
    for taken in ("bea", "BEA", " bea  "):
        reply = httpx.post(base + "/api/login", json={"token": TOKEN, "name": taken})
        assert reply.status_code == 409, taken
    again = httpx.post(base + "/api/login", json={"token": TOKEN, "name": "bea"}, cookies=first.cookies)
    assert again.status_code == 200
    assert httpx.get(base + "/api/state", headers=first.bearer).status_code == 401  # the old login is replaced
    httpx.post(base + "/api/logout", headers={"Authorization": f"Bearer {again.json()['session_token']}"})


def test_a_login_unused_for_the_idle_timeout_ends():
    now = [0.0]
    desk = ControlDesk("t", login_idle_timeout_s=60.0, clock=lambda: now[0])
    kept, idle = desk.login("t", "kept"), desk.login("t", "idle")
    desk.take(idle.session_token)
    now[0] = 50.0
    desk.who(kept.session_token)
    now[0] = 61.0
    assert desk.who(kept.session_token).name == "kept"
    with pytest.raises(AuthError):
        desk.who(idle.session_token)
    assert desk.controller() is None
    assert desk.login("t", "idle").name == "idle"  # the name is free again
    with pytest.raises(NameTakenError):
        desk.login("t", "Kept")


def test_a_name_whose_login_went_quiet_can_be_taken_by_a_new_login():
    now = [0.0]
    desk = ControlDesk("t", idle_release_s=60.0, clock=lambda: now[0])
    closed = desk.login("t", "ana")  # a browser closed without logging out
    now[0] = 59.0
    with pytest.raises(NameTakenError):
        desk.login("t", "ana")
    now[0] = 61.0
    reopened = desk.login("t", "ana")
    assert desk.peek(closed.session_token) is None and desk.peek(reopened.session_token).name == "ana"


# -- what is kept on disk --------------------------------------------------------------------


def test_the_store_is_readable_by_its_owner_only(tmp_path):
    from backend.planner.records import RunMode, SessionRecord, SessionStatus

    old = os.umask(0o022)
    try:
        with SessionStore(tmp_path / "sessions") as store:
            session = SessionRecord(
                id="s1", status=SessionStatus.RUNNING, mode=RunMode.STEP, robot="sim", started_wall_s=0.0
            )
            store.create_session(session)
            frame = store.save_frame("s1", "look", np.zeros((4, 4, 3), dtype=np.uint8), 0.0)
            files = [store.path, frame, *store.folder.glob("*.sqlite3-*")]
            folders = [store.folder, frame.parent, frame.parent.parent]
            modes = {str(p): stat.S_IMODE(p.stat().st_mode) for p in files + folders}
    finally:
        os.umask(old)
    assert len(files) >= 3, files  # the database, its WAL files and a frame
    for path in files:
        assert modes[str(path)] == 0o600, (path, oct(modes[str(path)]))
    for path in folders:
        assert modes[str(path)] == 0o700, (path, oct(modes[str(path)]))


# -- the robot's password ---------------------------------------------------------------------


def test_the_password_is_never_an_argument():
    from backend.cli import build_parser

    parser = build_parser()
    for command in ("serve", "run"):
        with pytest.raises(SystemExit):
            parser.parse_args([command, "--robot", "tcps://127.0.0.1:9503", "--password", "hunter2"])


def test_the_password_comes_from_a_private_file_the_environment_or_a_prompt(tmp_path):
    url = "tcps://127.0.0.1:9503"
    secret = tmp_path / "pw"
    secret.write_text("from-file\n")
    secret.chmod(0o600)
    never = lambda *_: pytest.fail("no prompt expected")  # noqa: E731
    assert robot_password(url, secret, environ={PASSWORD_ENV: "env"}, prompt=never) == "from-file"
    assert robot_password(url, None, environ={PASSWORD_ENV: "env"}, prompt=never) == "env"
    assert robot_password(url, None, environ={}, prompt=lambda _: "typed", interactive=lambda: True) == "typed"
    assert robot_password(url, None, environ={}, prompt=never, interactive=lambda: False) is None
    assert robot_password("tcp://127.0.0.1:9559", secret, environ={PASSWORD_ENV: "env"}, prompt=never) is None
    secret.chmod(0o644)
    with pytest.raises(PasswordSourceError, match="chmod 600"):
        robot_password(url, secret)


# -- the session's record and the jog deadman ---------------------------------------------------


def test_switching_a_session_to_autonomous_is_recorded(base, app, store, operator):
    me = operator("switcher")
    me.take_control()
    runtime = app.state.runtime
    if runtime.adapter.state().stopped:
        runtime.safety.release_stop()
    session = httpx.post(base + "/api/sessions", json={"mode": "step"}, headers=me.bearer, timeout=10.0).json()
    try:
        reply = httpx.post(base + "/api/session/autonomous", headers=me.bearer, timeout=10.0)
        assert reply.status_code == 200, reply.text
        assert store.get_session(session["id"]).mode.value == "autonomous"
        actions = [e.data.get("action") for e in store.events(session["id"], ["operator"])]
        assert "autonomous" in actions
    finally:
        httpx.post(base + "/api/session/stop", headers=me.bearer, timeout=10.0)
        wait_for(lambda: not runtime.sessions.busy(), 30.0)
        runtime.safety.release_stop()


def test_a_vanished_jog_stops_on_time_while_the_robots_state_cannot_be_read(base, app, operator, monkeypatch):
    me = operator("jogger")
    me.take_control()
    runtime = app.state.runtime
    adapter = runtime.adapter
    deadman_s = runtime.settings.app.jog_deadman_s
    stops: list[float] = []
    move_toward = adapter.move_toward

    def recording(vx, vy, wz):
        if vx == vy == wz == 0.0:
            stops.append(time.monotonic())
        return move_toward(vx, vy, wz)

    def unreadable():
        time.sleep(0.3)  # a slow link, then a failure: the state feed is stuck in here
        raise RobotError("the robot's state cannot be read")

    monkeypatch.setattr(adapter, "move_toward", recording)
    reply = httpx.post(
        base + "/api/teleop/jog", json={"vx_mps": 0.1, "vy_mps": 0.0, "wz_rad_s": 0.0}, headers=me.bearer
    )
    assert reply.status_code == 200, reply.text
    jogged = time.monotonic()
    monkeypatch.setattr(adapter, "state", unreadable)
    assert wait_for(lambda: stops, deadman_s + 1.0), "the jog was never stopped"
    assert stops[0] - jogged <= deadman_s + 0.1, f"stopped {stops[0] - jogged:.3f} s after the last jog"
    monkeypatch.undo()
