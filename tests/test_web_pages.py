"""The operator pages under web/: served by the app, self-contained, and calling only routes the API has.
They are assembled from web/shell.html (what every page shares) and one file per page in web/pages/.

One app for the module (its lifespan starts a simulated robot, which takes a few seconds), with a
session store and a reports folder of its own so the replay's frame URLs and the report links can be
followed the way the pages follow them. Browser-driven tests live elsewhere; these read the files.
"""

from __future__ import annotations

import json
import posixpath
import re
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

import backend.app.stored_files as stored_files
from backend.app.pages import PAGES_DIR, SHELL, assemble_page, assemble_pages
from backend.app.server import WEB_DIR
from backend.config import Settings
from backend.planner.records import Phase, PhaseOutcome, PhaseRecord, RunMode, SessionRecord, SessionStatus
from backend.served_app import create_app
from backend.sessions.store import SessionStore
from backend.util.images import blank, write_png  # noqa: E402
from tests.support.served import LOOPBACK_URL  # noqa: E402

TOKEN = "secret"

# Each page and the element ids that browser tests (and the page modules in web/js/) rely on.
LOGIN_IDS = (
    "login login-form login-token login-name login-button login-error panel whoami logout estop toasts view-link"
)
PAGE_IDS: dict[str, set[str]] = {
    "index.html": set(
        f"""{LOGIN_IDS} release status fault stopped-banner control-status take-control release-control take-over
        camera camera-overlay camera-select camera-note camera-info map map-info session-info phase-list phase-history
        start-step start-autonomous run-next retry pause resume session-step session-autonomous
        preview preview-summary approve reject jog-pad jog-forward jog-back jog-left jog-right jog-turn-left
        jog-turn-right jog-speed head-yaw head-pitch head-center hand-side hand-open hand-close""".split()
    ),
    "sessions.html": set(f"{LOGIN_IDS} session-list sessions-empty refresh".split()),
    "session.html": set(
        f"""{LOGIN_IDS} session-title session-summary session-error phase-rows replay-image replay-slider
        replay-prev replay-next replay-play replay-caption replay-map replay-map-info timeline event-list""".split()
    ),
    "reports.html": set(f"{LOGIN_IDS} report-list reports-empty reports-help refresh".split()),
}
PAGES = sorted(PAGE_IDS)
# Each page's own title, data-page and the nav link marked as the current one.
PAGE_HEADS = {
    "index.html": ("pepper-grasp · control", "control", "index.html"),
    "sessions.html": ("pepper-grasp · sessions", "sessions", "sessions.html"),
    "session.html": ("pepper-grasp · session", "session", "sessions.html"),
    "reports.html": ("pepper-grasp · reports", "reports", "reports.html"),
}
SESSION_ID = "20250101-120000-web001"
# The page modules: web/js/main.js, which every page loads as <script type="module">, and what it imports.
SCRIPTS = sorted(path.relative_to(WEB_DIR).as_posix() for path in (WEB_DIR / "js").rglob("*.js"))
ENTRY = "js/main.js"
MAX_MODULE_LINES = 400
URL_ATTRIBUTES = {"src", "href", "action", "formaction", "poster", "srcset", "data", "background", "manifest"}


class _Page(HTMLParser):
    """The ids, URL attributes, inline scripts and styles of one page."""

    def __init__(self) -> None:
        super().__init__()
        self.ids: list[str] = []
        self.urls: list[tuple[str, str, str]] = []  # (tag, attribute, value)
        self.code: list[str] = []  # inline <script> and <style> text, and style="" attributes
        self._in_code = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            value = value or ""
            if name == "id":
                self.ids.append(value)
            elif name in URL_ATTRIBUTES:
                self.urls.append((tag, name, value))
            elif name == "style" or name.startswith("on"):
                self.code.append(value)
        self._in_code = tag in ("script", "style")

    def handle_endtag(self, tag: str) -> None:
        self._in_code = False

    def handle_data(self, data: str) -> None:
        if self._in_code:
            self.code.append(data)


def _parse(text: str) -> _Page:
    page = _Page()
    page.feed(text)
    page.close()
    return page


@pytest.fixture(scope="module")
def reports_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("reports")
    write_png(folder / "grasp.png", blank(8, 6, (30, 120, 200)))
    (folder / "grasp.html").write_text("<html><body><img src='grasp.png' alt='plot'></body></html>")
    (folder / "notes.txt").write_text("not a report")
    return folder


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory):
    """A store with one finished session: two phases and two key frames, as the machine records them."""
    store = SessionStore(tmp_path_factory.mktemp("sessions"))
    now = time.time()
    session = SessionRecord(id=SESSION_ID, started_wall_s=now, mode=RunMode.STEP, robot="sim", trial=0)
    store.create_session(session)
    for seq, phase in enumerate((Phase.SEARCH, Phase.APPROACH)):
        record = PhaseRecord(
            session_id=SESSION_ID, seq=seq, phase=phase, started_robot_s=1.0 + seq, started_wall_s=now + seq
        )
        store.begin_phase(record)
        image = np.full((24, 32, 3), 40 * (seq + 1), dtype=np.uint8)
        store.save_frame(SESSION_ID, f"{phase.value}-look-top", image, 1.5 + seq, {"camera": "top"}, phase=phase)
        record.ended_robot_s, record.ended_wall_s = 2.0 + seq, now + seq + 1
        record.outcome = PhaseOutcome.SUCCEEDED
        store.end_phase(record)
    session.status, session.robot_time_s, session.ended_wall_s = SessionStatus.STOPPED, 2.0, now + 2
    store.update_session(session)
    yield store
    store.close()


@pytest.fixture(scope="module")
def client(store: SessionStore, reports_folder: Path):
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(stored_files, "reports_dir", lambda: reports_folder)
        with TestClient(create_app(Settings(), token=TOKEN, store=store), base_url=LOOPBACK_URL) as client:
            reply = client.post("/api/login", json={"token": TOKEN, "name": "page-test"})
            assert reply.status_code == 200, reply.text
            yield client


SERVED = assemble_pages(WEB_DIR)


def _web_text(name: str) -> str:
    """A file of web/, or for a page the HTML it is served as."""
    return SERVED[name] if name in SERVED else (WEB_DIR / name).read_text(encoding="utf-8")


# -- serving -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", PAGES)
def test_page_is_served_with_its_element_ids(client: TestClient, name: str) -> None:
    reply = client.get(f"/{name}")
    assert reply.status_code == 200
    assert reply.headers["content-type"].startswith("text/html")
    page = _parse(reply.text)
    missing = PAGE_IDS[name] - set(page.ids)
    assert not missing, f"{name} lacks the ids {sorted(missing)}"
    duplicated = sorted({i for i in page.ids if page.ids.count(i) > 1})
    assert not duplicated, f"{name} repeats the ids {duplicated}"
    sources = {value for _, attribute, value in page.urls if attribute in ("src", "href")}
    assert {ENTRY, "app.css"} <= sources, f"{name} does not load {ENTRY} and app.css"
    assert f'<script type="module" src="{ENTRY}"></script>' in reply.text, f"{name} does not load {ENTRY} as a module"
    assert 'data-page="' in reply.text


def test_root_serves_the_control_page(client: TestClient) -> None:
    reply = client.get("/")
    assert reply.status_code == 200
    assert reply.text == _web_text("index.html") == client.get("/index.html").text


@pytest.mark.parametrize(("name", "kind"), [*((script, "javascript") for script in SCRIPTS), ("app.css", "text/css")])
def test_assets_are_served(client: TestClient, name: str, kind: str) -> None:
    reply = client.get(f"/{name}")
    assert reply.status_code == 200
    assert kind in reply.headers["content-type"]
    assert reply.text == _web_text(name)


def test_the_page_modules_are_small_and_each_reached_from_the_entry() -> None:
    """Native ES modules, no build step: each at most 400 lines, importing the others by relative path and
    the command table by its absolute one (/commands.js, generated by the app), every one reached from
    js/main.js."""
    assert not (WEB_DIR / "app.js").exists(), "the one-file script is gone: web/js/ holds the modules"
    reached, waiting = set(), [ENTRY]
    while waiting:
        name = waiting.pop()
        if name in reached:
            continue
        reached.add(name)
        for target in MODULE_IMPORT.findall(_web_text(name)):
            if target == "/commands.js":
                continue
            assert target.startswith(("./", "../")) and target.endswith(".js"), f"{name} imports {target!r}"
            resolved = posixpath.normpath(posixpath.join(posixpath.dirname(name), target))
            assert resolved in SCRIPTS, f"{name} imports {target!r}, which web/js/ lacks"
            waiting.append(resolved)
    assert reached == set(SCRIPTS), f"modules nothing imports: {sorted(set(SCRIPTS) - reached)}"
    for name in SCRIPTS:
        lines = _web_text(name).count("\n")
        assert lines <= MAX_MODULE_LINES, f"{name} has {lines} lines"


def test_the_modules_copy_no_list_of_the_server() -> None:
    """The phases, the cameras and the commands' paths come from /commands.js; only the front door (log in
    and out, the robot list, a robot's login) is called by a literal path, beside the prefix that sends a
    robot's command to another robot."""
    front_door = {"/api/login", "/api/logout", "/api/robots", "/api/robots/{robot}/login", "/api/robots/{robot}/"}
    for name in SCRIPTS:
        text = _web_text(name)
        literal = {match.split("?")[0] for match in API_LITERAL.findall(text)}
        assert literal <= front_door, f"{name} names {sorted(literal - front_door)}: call them by their command names"
        assert '"search", "approach"' not in text and '"top", "bottom"' not in text, f"{name} copies a list"
        assert "ROBOT_PATHS" not in text


def test_the_served_pages_are_exactly_the_assembled_ones() -> None:
    assert sorted(SERVED) == PAGES
    assert not any((WEB_DIR / name).exists() for name in PAGES), "a page file left beside the shell would be stale"


def _between(text: str, start: str, end: str) -> str:
    """The first `start`...`end` block of `text`, both included."""
    head = text.index(start)
    return text[head : text.index(end, head) + len(end)]


# What the shell writes once for every page: a marker of each part and where the part starts and ends.
SHELL_PARTS = {
    "head": ('href="app.css"', "<head>", "</head>"),
    "top bar": ('id="estop"', '<header class="topbar">', "</header>"),
    "login card": ('id="login-form"', '<section class="card login"', "</section>"),
    "toasts": ('id="toasts"', '<div class="toasts"', "</div>"),
}


def test_the_shared_parts_are_written_once_in_the_shell() -> None:
    sources = {
        path.relative_to(WEB_DIR).as_posix(): path.read_text(encoding="utf-8")
        for path in WEB_DIR.rglob("*")
        if path.suffix in (".html", ".js")
    }
    assert SHELL in sources and {f"{PAGES_DIR}/{name}" for name in PAGES} <= set(sources)
    for part, (marker, _, _) in SHELL_PARTS.items():
        holders = {name: text.count(marker) for name, text in sources.items() if marker in text}
        assert holders == {SHELL: 1}, f"the {part} ({marker}) is written in {holders}, not once in {SHELL}"
    for name in PAGES:
        text = sources[f"{PAGES_DIR}/{name}"]
        for tag in ("<html", "<head", "<body", "<main", "<nav", 'id="panel"', "<title"):
            assert tag not in text, f"{PAGES_DIR}/{name} repeats the shell's {tag}"


@pytest.mark.parametrize("name", PAGES)
def test_every_page_has_the_shells_parts_and_its_own_head(client: TestClient, name: str) -> None:
    served = client.get(f"/{name}").text
    shell = _web_text(SHELL)
    for part, (_, start, end) in SHELL_PARTS.items():
        expected = _between(shell, start, end).replace("{{title}}", PAGE_HEADS[name][0])
        got = _between(served, start, end).replace(' aria-current="page"', "")
        assert got == expected, f"{name}'s {part} differs from the shell's"
    title, data_page, current = PAGE_HEADS[name]
    assert f"<title>{title}</title>" in served
    assert f'<body data-page="{data_page}">' in served
    nav = _between(served, "<nav>", "</nav>")
    assert re.findall(r'<a href="([^"]+)" aria-current="page">', nav) == [current]
    assert served.count('aria-current="page"') == 1
    assert "{{" not in served


@pytest.mark.parametrize(
    "path",
    ["/shell.html", "/Shell.html", "/pages/index.html", "/pages/", "/%2e%2e/web/shell.html", "/%2e%2e/web/pages/"],
)
def test_the_shell_and_page_files_are_not_served(client: TestClient, path: str) -> None:
    assert client.get(path).status_code == 404


NAV = '<nav><a href="x.html"></a></nav>'


@pytest.mark.parametrize(
    ("shell", "source", "error"),
    [
        (None, "<p>no header</p>", "does not start with"),
        (None, "<!--\n  title: t\n  page: p\n-->\n<p></p>", "header names"),
        (None, "<!--\n  title: t\n  page: p\n  nav: nowhere.html\n-->\n<p></p>", "no single"),
        (NAV + "{{other}}", "<!--\n  title: t\n  page: p\n  nav: x.html\n-->\n", "no value"),
    ],
)
def test_a_malformed_page_or_shell_stops_the_assembly(shell: str | None, source: str, error: str) -> None:
    with pytest.raises(ValueError, match=error):
        assemble_page(shell or _web_text(SHELL), source)


def test_a_page_s_content_is_inserted_as_written() -> None:
    page = assemble_page(
        NAV + "<title>{{title}}</title>{{content}}", "<!--\ntitle: a<b\npage: p\nnav: x.html\n-->\n{{title}}"
    )
    assert page == '<nav><a href="x.html" aria-current="page"></a></nav><title>a&lt;b</title>{{title}}'


def test_pages_work_without_a_login_but_the_api_does_not(client: TestClient) -> None:
    stranger = TestClient(
        client.app, base_url=LOOPBACK_URL
    )  # the same running app (no second lifespan), a browser without the cookie
    assert stranger.get("/index.html").status_code == 200
    reply = stranger.get("/api/control")
    assert reply.status_code == 401
    assert "log in" in reply.json()["detail"]


def test_the_3d_view_is_linked() -> None:
    for name in PAGES:
        hrefs = {value for _, attribute, value in _parse(_web_text(name)).urls if attribute == "href"}
        assert "/view/" in hrefs, f"{name} has no link to the 3D view"


# -- self-contained -----------------------------------------------------------------------------

EXTERNAL = re.compile(r"\b(?:https?|wss?|ftp)://|(?:^|[\s\"'(=])//[a-z0-9.-]+\.[a-z]{2,}", re.I)


def test_pages_reference_no_external_hosts() -> None:
    for name in PAGES:
        page = _parse(_web_text(name))
        for tag, attribute, value in page.urls:
            value = value.strip()
            assert not value.startswith("//"), f"{name}: <{tag} {attribute}={value!r}> names another host"
            scheme = re.match(r"([a-z][a-z0-9+.-]*):", value, re.I)
            assert scheme is None, f"{name}: <{tag} {attribute}={value!r}> is not a path on this app"
        for code in page.code:
            assert not EXTERNAL.search(code), f"{name}: inline code names another host"
    for name in (*SCRIPTS, "app.css"):
        text = _web_text(name)
        assert not EXTERNAL.search(text), f"{name} names another host: {EXTERNAL.search(text).group(0)!r}"
    css = _web_text("app.css")
    assert "@import" not in css
    for target in re.findall(r"url\(\s*['\"]?([^'\")]*)", css):
        assert not re.match(r"[a-z][a-z0-9+.-]*:|//", target, re.I), f"app.css loads {target!r}"


# -- the API calls the pages make ---------------------------------------------------------------

API_LITERAL = re.compile(r"[\"'`](/api/[^\"'`\s]*)[\"'`]")
API_CALL = re.compile(r"\bapi\.(get|post|delete|patch|put)\(\s*[\"'`](/api/[^\"'`\s]*)[\"'`]")
# A call by the command table's name (api.call("jog", body)), or the address of one (api.url("report", ...)).
COMMAND_USE = re.compile(r"\bapi\.(call|url)\(\s*([\"'`]?)(\w*)")
# One row of /commands.js: `  "jog": Object.freeze({"method": "POST", "path": "/api/teleop/jog", ...}),`
COMMAND_ROW = re.compile(r'^  "(\w+)": Object\.freeze\((\{.*\})\),$', re.M)
MODULE_IMPORT = re.compile(r'^import .* from "([^"]+)";$', re.M)


def _commands(client: TestClient) -> dict[str, dict]:
    """The command table as the pages import it: /commands.js, served like app.css, without a login."""
    stranger = TestClient(client.app, base_url=LOOPBACK_URL)
    reply = stranger.get("/commands.js")
    assert reply.status_code == 200 and "javascript" in reply.headers["content-type"]
    table = {name: json.loads(row) for name, row in COMMAND_ROW.findall(reply.text)}
    assert table and all(set(row) == {"method", "path", "access", "robot"} for row in table.values()), reply.text
    return table


def _api_calls(commands: dict[str, dict]) -> tuple[set[str], set[tuple[str, str]]]:
    """Every /api path the pages name or call, and (method, path) for the calls: the front door's by their
    literal paths (api.get, api.post), the rest by their names in the command table (api.call, api.url)."""
    texts = {name: _web_text(name) for name in (*SCRIPTS, *PAGES)}
    paths = {match.split("?")[0] for text in texts.values() for match in API_LITERAL.findall(text)}
    calls = {(method.upper(), path.split("?")[0]) for text in texts.values() for method, path in API_CALL.findall(text)}
    for name, text in texts.items():
        for how, quote, command in COMMAND_USE.findall(text):
            assert quote and command, f"{name}: api.{how}() with a name that is not a literal"
            assert command in commands, f"{name}: api.{how}({command!r}): /commands.js has no such command"
            paths.add(commands[command]["path"])
            calls.add((commands[command]["method"], commands[command]["path"]))
    return paths, calls


def _route_for(path: str, schema_paths: dict) -> str | None:
    """The OpenAPI path that `path` calls; `{name}` segments on either side match any one segment."""
    segments = path.strip("/").split("/")
    for candidate in schema_paths:
        other = candidate.strip("/").split("/")
        if len(other) == len(segments) and all(
            a == b or (a.startswith("{") and a.endswith("}")) or (b.startswith("{") and b.endswith("}"))
            for a, b in zip(segments, other, strict=True)
        ):
            return candidate
    return None


def test_the_pages_call_only_routes_the_api_has(client: TestClient) -> None:
    schema_paths = client.get("/openapi.json").json()["paths"]
    commands = _commands(client)
    for name, row in commands.items():  # the table the pages call by
        route = _route_for(row["path"], schema_paths)
        assert route and row["method"].lower() in schema_paths[route], f"/commands.js: {name} {row} is no route"
    paths, calls = _api_calls(commands)
    unknown = sorted(p for p in paths if _route_for(p, schema_paths) is None)
    assert not unknown, f"the pages call routes the API lacks: {unknown}"
    for method, path in sorted(calls):
        route = _route_for(path, schema_paths)
        assert method.lower() in schema_paths[route], f"{method} {path}: {route} has only {sorted(schema_paths[route])}"
    # The calls the brief asks the pages to make are all there.
    expected = {
        ("POST", "/api/login"),
        ("GET", "/api/control"),
        ("POST", "/api/control"),
        ("DELETE", "/api/control"),
        ("GET", "/api/state"),
        ("GET", "/api/camera"),
        ("GET", "/api/camera/latest.jpg"),
        ("GET", "/api/plan"),
        ("POST", "/api/sessions"),
        ("GET", "/api/sessions"),
        ("GET", "/api/sessions/{id}"),
        ("GET", "/api/sessions/{id}/events"),
        ("POST", "/api/phases/run"),
        ("POST", "/api/preview"),
        ("POST", "/api/target/pixel"),
        ("POST", "/api/teleop/jog"),
        ("POST", "/api/teleop/head"),
        ("POST", "/api/teleop/hand"),
        ("POST", "/api/session/pause"),
        ("POST", "/api/session/resume"),
        ("POST", "/api/estop"),
        ("POST", "/api/estop/release"),
        ("GET", "/api/reports"),
    }
    assert expected <= calls, f"the pages make no {sorted(expected - calls)}"
    assert {"/api/sessions/{id}/frames/{name}", "/api/reports/{name}"} <= paths


def test_the_jog_renews_within_the_deadman() -> None:
    text = _web_text("js/control/teleop.js")
    period = int(re.search(r"JOG_PERIOD_MS\s*=\s*(\d+)", text).group(1))
    assert period <= 250 < Settings().app.jog_deadman_s * 1000
    for event in ("pointerdown", "pointerup", "pointerleave"):
        assert f'"{event}"' in text


# -- what the pages read, read the way they read it ---------------------------------------------


def test_login_cookie_authorises_the_pages_calls(client: TestClient) -> None:
    reply = client.get("/api/control")
    assert reply.status_code == 200
    assert reply.json()["you"] == "page-test"
    plan = client.get("/api/plan").json()
    assert {"session_id", "status", "mode", "running_phase", "next_phase", "preview_pending", "phases"} <= set(plan)


def test_the_camera_image_and_its_boxes(client: TestClient) -> None:
    deadline = time.monotonic() + 20
    while (reply := client.get("/api/camera/latest.jpg")).status_code == 503 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert reply.status_code == 200
    assert reply.headers["content-type"] == "image/jpeg"
    assert reply.content[:2] == b"\xff\xd8"
    info = client.get("/api/camera").json()
    assert {"camera", "width_px", "height_px", "detections", "target"} <= set(info)


def test_the_session_list_links_to_a_replay_whose_frames_load(client: TestClient) -> None:
    sessions = client.get("/api/sessions", params={"limit": 200}).json()
    assert SESSION_ID in [s["id"] for s in sessions]
    detail = client.get(f"/api/sessions/{SESSION_ID}").json()
    assert [p["phase"] for p in detail["phases"]] == ["search", "approach"]
    events = client.get(f"/api/sessions/{SESSION_ID}/events").json()
    frames = [e for e in events if e["kind"] == "frame"]
    assert len(frames) == 2
    for event in frames:
        name = re.split(r"[\\/]", event["data"]["path"])[-1]  # as session.js's frameName() takes it
        reply = client.get(f"/api/sessions/{SESSION_ID}/frames/{name}")
        assert reply.status_code == 200
        assert reply.headers["content-type"] == "image/jpeg"
    assert client.get(f"/api/sessions/{SESSION_ID}/events", params={"kind": "frame"}).json() == frames


def test_the_reports_page_links(client: TestClient) -> None:
    reports = {r["name"]: r for r in client.get("/api/reports").json()}
    assert set(reports) == {"grasp.html", "grasp.png"}
    png = client.get("/api/reports/grasp.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    page = client.get("/api/reports/grasp.html")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    # The HTML report names its plot relatively: it resolves beside it, under /api/reports/.
    assert "src='grasp.png'" in page.text
