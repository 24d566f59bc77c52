"""The 3D view: served through the app's own port at /view/ to logged-in operators only, live from the
robot's state, each panel acting as the login its own socket was opened with, viser's own port closed to
everything but the app's proxy, and gone (its port free) once closed.

The app runs for real here (uvicorn on a free loopback port, the simulated Pepper behind it), reached
with httpx and real websockets (the `websockets` package); the browser test drives a headless Chromium
against it.
"""

from __future__ import annotations

import contextlib
import math
import socket
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

pytest.importorskip("viser")
pytest.importorskip("uvicorn")

import viser  # noqa: E402
from fastapi import FastAPI  # noqa: E402
from starlette.routing import Mount  # noqa: E402
from websockets.exceptions import ConnectionClosed, InvalidStatus  # noqa: E402
from websockets.sync.client import ClientConnection  # noqa: E402
from websockets.sync.client import connect as ws_connect  # noqa: E402

from backend.app import viewer_proxy  # noqa: E402
from backend.app.live.feed import FramePacket, Topic  # noqa: E402
from backend.app.schemas import CameraFrameInfo, DetectionInfo, PlanInfo  # noqa: E402
from backend.app.viewer import (  # noqa: E402
    FRUSTUM_SCALE,
    Viewer,
    ViewerGateError,
    annotate,
    base_pose_matrix,
    frustum_extent,
    install_ticket_gate,
    phase_markdown,
    pixel_on_frustum,
    ray_meets_height,
    start_viewer,
    start_viser_server,
    stop_viser_server,
    vertical_fov,
)
from backend.app.viewer import scene as viewer_module  # noqa: E402
from backend.app.viewer.layout import MAP_OBSTACLE_HEIGHT_M, MAP_TARGET_RGB  # noqa: E402
from backend.app.viewer_proxy import SESSION_COOKIE, TICKET_HEADER, ViewerProxy  # noqa: E402
from backend.config import Settings  # noqa: E402
from backend.mapping.world_map import MappedObjectRecord, MappedObstacleRecord, MappedSurfaceRecord, MapSnapshot  # noqa: E402
from backend.perception.depth_cloud import DepthCloud  # noqa: E402
from backend.planner.records import FailureCause, Phase, PhaseOutcome, PhaseRecord, RunMode  # noqa: E402
from backend.served_app import create_app  # noqa: E402
from backend.util.images import encode_jpeg  # noqa: E402
from tests.support.served import serve_app, wait_for  # noqa: E402
from tests.support.view_client import ViewClient  # noqa: E402

TOKEN = "secret"
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
PROTOCOL = f"viser-v{viser.__version__}"  # what viser's page asks for; viser refuses any other version


@pytest.fixture(scope="module")
def served():
    """The app on a free loopback port: (base URL, the FastAPI app)."""
    settings = Settings()
    settings = settings.model_copy(update={"app": settings.app.model_copy(update={"bus_enabled": False})})
    app = create_app(settings, token=TOKEN)
    with serve_app(app) as base:
        yield base, app


@pytest.fixture(scope="module")
def viewer(served) -> Viewer:
    _, app = served
    viewers = [e for e in app.state.extras if isinstance(e, Viewer)]
    assert len(viewers) == 1
    return viewers[0]


@pytest.fixture(scope="module")
def proxy_alone(served, viewer) -> str:
    """The viewer's proxy on a bare app, with nothing in front of it (no Host or Origin checks of the
    app's own): its refusals are its own. Same control desk and viewer as the app's."""
    _, app = served
    bare = FastAPI()
    bare.state.desk = app.state.desk
    ViewerProxy(viewer.port, viewer.tickets, max_message_bytes=viewer.proxy.max_message_bytes).install(bare)
    with serve_app(bare, lifespan="off") as base:
        yield base


@pytest.fixture(params=["app", "proxy alone"])
def front(request, served) -> str:
    """The base URL the view is reached through: the whole app, or its proxy alone."""
    return served[0] if request.param == "app" else request.getfixturevalue("proxy_alone")


# -- pure parts -------------------------------------------------------------------------------------


def frame_info(**changes) -> CameraFrameInfo:
    values = dict(
        camera="top",
        capture_time_s=0.0,
        width_px=320,
        height_px=240,
        T_base_camera=np.eye(4).tolist(),
        fx_px=280.0,
        fy_px=280.0,
        cx_px=160.0,
        cy_px=120.0,
    )
    values.update(changes)
    return CameraFrameInfo(**values)


def test_the_viewer_server_starts_and_stops_printing_nothing_on_stdout(capsys):
    server = start_viser_server(0)  # its banner names viser's own port, not the app's /view/
    try:
        assert server.get_host() == "127.0.0.1"
    finally:
        stop_viser_server(server)
    assert capsys.readouterr().out == ""


def test_a_click_on_a_frustum_image_names_the_pixel_under_it():
    info = frame_info()
    fov = vertical_fov(info)
    half_w, half_h, depth = frustum_extent(fov, 320 / 240, FRUSTUM_SCALE)
    assert half_w / half_h == pytest.approx(320 / 240)
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 0.5)  # the camera somewhere in the world, looking along world +z
    eye = np.array([1.0, 2.0, 0.0])  # a viewer's eye behind the camera
    for (x, y), expected in (((0.0, 0.0), (160, 120)), ((-half_w / 2, half_h / 2), (80, 180))):
        on_plane = np.array([1.0 + x, 2.0 + y, 0.5 + depth])
        direction = (on_plane - eye) / np.linalg.norm(on_plane - eye)
        hit = pixel_on_frustum(T, info, fov, eye, direction)
        assert hit is not None
        assert hit[1] == pytest.approx(expected, abs=1e-6)
    assert pixel_on_frustum(T, info, fov, eye, np.array([1.0, 0.0, 0.0])) is None  # beside it
    assert pixel_on_frustum(T, info, fov, eye, np.array([0.0, 0.0, -1.0])) is None  # away from it


def test_a_click_elsewhere_meets_the_support_plane():
    distance, point = ray_meets_height(np.array([0.0, 0.0, 1.75]), np.array([1.0, 0.0, -1.0]) / math.sqrt(2), 0.75)
    assert point == pytest.approx([1.0, 0.0, 0.75])
    assert distance == pytest.approx(math.sqrt(2))
    assert ray_meets_height(np.zeros(3), np.array([1.0, 0.0, 0.0]), 0.75) is None  # level: never
    assert ray_meets_height(np.zeros(3), np.array([0.0, 0.0, -1.0]), 0.75) is None  # behind the eye


def test_detections_are_drawn_and_the_target_box_is_red():
    image = np.full((240, 320, 3), 128, dtype=np.uint8)
    box = DetectionInfo(label="bottle", score=0.91, box_xyxy_px=(100.0, 60.0, 160.0, 200.0))
    packet = FramePacket(
        frame_info(detections=[box], target=box.model_copy(update={"label": "target"})), encode_jpeg(image, 90)
    )
    drawn = annotate(packet)
    assert drawn.shape == (240, 320, 3)
    r, g, b = (int(v) for v in drawn[130, 100])  # on the target box's left edge
    assert r > 200 and g < 100 and b < 100
    assert np.abs(drawn[130, 130].astype(int) - 128).max() < 12  # inside the box: the image as it was


def test_the_phase_list_marks_outcomes_the_running_and_the_next_phase(log_in):
    assert "No session" in phase_markdown(None)
    done = PhaseRecord(
        session_id="s1",
        seq=0,
        phase=Phase.SEARCH,
        started_robot_s=0.0,
        started_wall_s=0.0,
        outcome=PhaseOutcome.SUCCEEDED,
    )
    failed = done.model_copy(
        update={"seq": 1, "phase": Phase.APPROACH, "outcome": PhaseOutcome.FAILED, "cause": FailureCause.LOST_TARGET}
    )
    plan = PlanInfo(
        session_id="s1",
        status="running",
        mode=RunMode.STEP,
        running_phase=Phase.REFINE,
        next_phase=Phase.REACH,
        phases=[done, failed],
        preview_pending=True,
        preview={
            "hand": "right",
            "target_base_m": [0.4, -0.14, 0.72],
            "pregrasp": ik_record(0.052),
            "grasp": ik_record(0.041),
            "lift": ik_record(0.04),
            "com_margin_required_m": 0.04,
        },
    )
    text = phase_markdown(plan)
    assert "● search succeeded" in text
    assert "■ approach **failed**: lost\\_target" in text  # every value escaped: shown as lost_target
    assert "▶ refine **running**" in text
    assert "reach **next**" in text
    assert "Reach preview waiting" in text
    assert "Centre of mass 4.1 cm inside the wheels (at least 4.0 cm kept)" in text


def ik_record(com_margin_m: float, com_xy=(0.049, -0.01)) -> dict:
    return {
        "reached": True,
        "residual_m": 0.001,
        "joints_rad": {"RShoulderPitch": 0.2, "base_x": 0.1},
        "com_base_m": [*com_xy, 0.4],
        "com_margin_m": com_margin_m,
    }


# -- through the app's port: who may see and command the view ----------------------------------------------


def login(base: str, name: str) -> str:
    """A session token, as POST /api/login gives it."""
    reply = httpx.post(base + "/api/login", json={"token": TOKEN, "name": name}, timeout=10.0)
    reply.raise_for_status()
    return reply.json()["session_token"]


@pytest.fixture
def log_in(served):
    """Log operators in by name (their session tokens); whoever is still logged in is logged out after."""
    base, app = served
    tokens: list[str] = []

    def log_in(name: str) -> str:
        tokens.append(login(base, name))
        return tokens[-1]

    yield log_in
    for token in tokens:
        with contextlib.suppress(Exception):
            app.state.desk.logout(token)


def logout(base: str, session_token: str) -> None:
    cookie = {"Cookie": f"{SESSION_COOKIE}={session_token}"}
    httpx.post(base + "/api/logout", headers=cookie, timeout=10.0).raise_for_status()


def view_socket(
    base: str,
    session_token: str | None = None,
    origin: str | None = "own",
    bearer: str | None = None,
) -> ClientConnection:
    """A websocket to the view through the app's port, as a browser opens it: its own origin unless said."""
    headers = {}
    if session_token is not None:
        headers["Cookie"] = f"{SESSION_COOKIE}={session_token}"
    if bearer is not None:
        headers["Authorization"] = f"Bearer {bearer}"
    return ws_connect(
        base.replace("http://", "ws://") + "/view",
        subprotocols=[PROTOCOL],
        origin=base if origin == "own" else origin,
        additional_headers=headers,
        open_timeout=10.0,
        max_size=None,
    )


def viser_socket(port: int, ticket: str | None = None) -> ClientConnection:
    """A websocket straight to viser's own loopback port, speaking its protocol."""
    return ws_connect(
        f"ws://127.0.0.1:{port}/",
        subprotocols=[PROTOCOL],
        additional_headers={TICKET_HEADER: ticket} if ticket is not None else {},
        open_timeout=10.0,
        max_size=None,
    )


def received_until_closed(ws: ClientConnection, timeout_s: float = 10.0) -> list:
    """Every message the socket gets until the server closes it; an AssertionError if it stays open."""
    got = []
    deadline = time.monotonic() + timeout_s
    with contextlib.suppress(ConnectionClosed):
        while (left := deadline - time.monotonic()) > 0:
            with contextlib.suppress(TimeoutError):
                got.append(ws.recv(timeout=left))
        raise AssertionError(f"still open after {timeout_s} s ({len(got)} messages)")
    return got


def refused_handshake(open_socket) -> int:
    """The HTTP status that answered a websocket handshake that was not let through."""
    with pytest.raises(InvalidStatus) as refused:
        open_socket().close()
    return refused.value.response.status_code


@pytest.fixture
def upstream_connects(monkeypatch) -> list[dict]:
    """The proxy's upstream connections to viser, recorded (each one's keyword arguments)."""
    opened: list[dict] = []
    real = viewer_proxy.connect

    def recording(*args, **kwargs):
        opened.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(viewer_proxy, "connect", recording)
    return opened


def test_the_viewer_is_served_through_the_apps_own_port_to_a_login(served, viewer, log_in):
    base, app = served
    alice = log_in("page-alice")
    page = httpx.get(base + "/view/", headers={"Cookie": f"{SESSION_COOKIE}={alice}"}, timeout=10.0)
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert "<title>Viser</title>" in page.text
    with_bearer = httpx.get(base + "/view/", headers={"Authorization": f"Bearer {alice}"}, timeout=10.0)
    assert with_bearer.status_code == 200
    moved = httpx.get(base + "/view", timeout=10.0)
    assert moved.status_code == 307 and moved.headers["location"] == "/view/"
    extras = httpx.get(base + "/api/extras", headers={"Authorization": f"Bearer {alice}"}, timeout=10.0).json()
    assert extras["Viewer"] == {"viewer_port": viewer.port, "path": "/view/"}
    assert viewer.port != int(base.rsplit(":", 1)[1])
    # The proxy's routes come before the pages' static files at "/", which would otherwise answer.
    routes = app.router.routes
    mounts = [i for i, r in enumerate(routes) if isinstance(r, Mount)]
    mine = [i for i, r in enumerate(routes) if getattr(r, "path", "").startswith("/view")]
    assert len(mine) == 4 and (not mounts or max(mine) < min(mounts))


def test_without_a_login_the_view_sends_a_browser_to_the_login_page_and_proxies_nothing(front):
    base = front
    for cookie in ({}, {"Cookie": f"{SESSION_COOKIE}=not-a-session"}):
        page = httpx.get(base + "/view/", headers={"Accept": "text/html", **cookie}, timeout=10.0)
        assert page.status_code == 303 and page.headers["location"] == "/"
        asset = httpx.get(base + "/view/index.html", headers={"Accept": "*/*", **cookie}, timeout=10.0)
        assert asset.status_code == 401 and "Viser" not in asset.text


def test_the_link_route_that_handed_a_login_to_another_socket_is_gone(served, log_in):
    base, _ = served
    alice = log_in("link-alice")
    reply = httpx.get(base + "/view/_link/some-nonce", headers={"Cookie": f"{SESSION_COOKIE}={alice}"}, timeout=10.0)
    assert reply.status_code == 404  # viser's own answer: nothing here knows the path


def test_a_websocket_without_a_live_login_is_refused_and_nothing_goes_upstream(
    served, front, upstream_connects, log_in
):
    base = front
    assert refused_handshake(lambda: view_socket(base)) == 403
    assert refused_handshake(lambda: view_socket(base, "not-a-session")) == 403
    assert refused_handshake(lambda: view_socket(base, bearer="not-a-session", origin=None)) == 403
    ended = log_in("ended")
    logout(served[0], ended)
    assert refused_handshake(lambda: view_socket(base, ended)) == 403
    assert upstream_connects == []


def test_a_live_login_from_another_origin_is_refused(front, upstream_connects, log_in):
    base = front
    alice = log_in("origin-alice")
    assert refused_handshake(lambda: view_socket(base, alice, origin="http://evil.example")) == 403
    assert refused_handshake(lambda: view_socket(base, alice, origin="http://127.0.0.1:1")) == 403  # another port
    assert refused_handshake(lambda: view_socket(base, alice, origin="null")) == 403
    assert refused_handshake(lambda: view_socket(base, alice, origin=None)) == 403  # a cookie alone is not enough
    assert refused_handshake(lambda: view_socket(base, bearer=alice, origin="http://evil.example")) == 403
    assert upstream_connects == []


def test_a_logged_in_socket_from_the_apps_origin_receives_the_scene_as_its_own_login(front, viewer, log_in):
    base = front
    alice = log_in("scene-alice")
    with view_socket(base, alice) as ws:
        assert ws.subprotocol == PROTOCOL
        first = ws.recv(timeout=10.0)
        assert isinstance(first, bytes) and len(first) > 0
        # viser knows the socket by its client id: that id maps to the login the socket was opened with.
        assert wait_for(lambda: alice in viewer._sessions.values(), 5.0)
    script = log_in("scene-script")
    with view_socket(base, bearer=script, origin=None) as ws:  # a script: the bearer header, no Origin
        assert isinstance(ws.recv(timeout=10.0), bytes)


def test_viser_port_sends_nothing_to_a_socket_without_a_ticket(viewer):
    for ticket in (None, "", "made-up-ticket"):
        with viser_socket(viewer.port, ticket) as ws:
            assert received_until_closed(ws) == []  # no scene, no camera image, no panel: only the close
            assert ws.close_code == 1008


def test_a_ticket_lets_in_one_socket_once_and_not_after_it_expires(served, viewer, monkeypatch, log_in):
    base, _ = served
    alice = log_in("ticket-alice")
    minted: list[str] = []
    mint = viewer.tickets.mint
    monkeypatch.setattr(viewer.tickets, "mint", lambda session: minted.append(mint(session)) or minted[-1])
    with view_socket(base, alice) as ws:
        assert isinstance(ws.recv(timeout=10.0), bytes)
        (used,) = minted
        with viser_socket(viewer.port, used) as replay:  # the proxy's ticket, used again
            assert received_until_closed(replay) == []
    # A fresh ticket for a live login is what opens viser's port; the same ticket a second time does not.
    fresh = mint(alice)
    with viser_socket(viewer.port, fresh) as ws:
        assert isinstance(ws.recv(timeout=10.0), bytes)
    with viser_socket(viewer.port, fresh) as ws:
        assert received_until_closed(ws) == []
    monkeypatch.setattr(viewer.tickets, "ttl_s", 0.05)
    stale = mint(alice)
    time.sleep(0.2)
    with viser_socket(viewer.port, stale) as ws:
        assert received_until_closed(ws) == []
    for_ended_login = mint(alice)
    logout(base, alice)
    with viser_socket(viewer.port, for_ended_login) as ws:
        assert received_until_closed(ws) == []


def test_the_gate_closes_a_socket_that_connected_before_it_was_there():
    server = start_viser_server(0)
    try:
        with viser_socket(server.get_port()) as early:
            assert wait_for(lambda: server._websock_server._live_connections, 5.0)
            install_ticket_gate(server, admit=lambda client_id, ticket: True, forget=lambda client_id: None)
            received_until_closed(early)  # what an ungated server sent before: the gate ends it
            assert early.close_code == 1008
    finally:
        stop_viser_server(server)


def test_the_viewer_does_not_start_when_viser_cannot_be_gated(monkeypatch):
    class ChangedViser:  # a viser whose websocket server has none of the internals the gate uses
        _websock_server = object()

    with pytest.raises(ViewerGateError, match="changed"):
        install_ticket_gate(ChangedViser(), admit=lambda client_id, ticket: True, forget=lambda client_id: None)
    monkeypatch.setattr(viser, "__version__", "1.2.0")
    with pytest.raises(ViewerGateError, match="1.2.0"):
        install_ticket_gate(ChangedViser(), admit=lambda client_id, ticket: True, forget=lambda client_id: None)
    monkeypatch.undo()

    def no_gate(*args, **kwargs):
        raise ViewerGateError("no gate here")

    stopped = []
    monkeypatch.setattr(viewer_module, "install_ticket_gate", no_gate)
    monkeypatch.setattr(viewer_module, "stop_viser_server", lambda server: (stopped.append(server), server.stop()))
    settings = Settings()
    settings = settings.model_copy(update={"app": settings.app.model_copy(update={"viewer_port": 0})})
    assert start_viewer(object(), None, settings) is None  # type: ignore[arg-type]
    (server,) = stopped  # viser was stopped again: its port serves nothing
    with pytest.raises(ConnectionRefusedError), socket.create_connection(("127.0.0.1", server.get_port()), 2.0):
        pass


def test_logging_out_closes_the_view_within_2_s(served, log_in):
    base, _ = served
    alice = log_in("logout-alice")
    with view_socket(base, alice) as ws:
        assert isinstance(ws.recv(timeout=10.0), bytes)
        t0 = time.monotonic()
        logout(base, alice)
        received_until_closed(ws, timeout_s=3.0)
        assert time.monotonic() - t0 < 2.0
        assert ws.close_code == 1008


def test_an_expired_login_closes_the_view(served, monkeypatch, log_in):
    base, app = served
    alice = log_in("expiring-alice")
    with view_socket(base, alice) as ws:
        assert isinstance(ws.recv(timeout=10.0), bytes)
        monkeypatch.setattr(app.state.desk, "login_idle_timeout_s", 0.5)  # unused for half a second: over
        received_until_closed(ws, timeout_s=3.0)
        assert ws.close_code == 1008
    assert app.state.desk.peek(alice) is None


def test_an_oversized_message_closes_the_socket_with_1009_and_is_not_forwarded(served, viewer, monkeypatch, log_in):
    base, _ = served
    limit = viewer.settings.app.max_websocket_message_bytes
    forwarded: list[int] = []
    real = viewer_proxy.connect

    async def recording(*args, **kwargs):
        upstream = await real(*args, **kwargs)
        send = upstream.send

        async def counted(message, *more, **options):
            forwarded.append(len(message))
            return await send(message, *more, **options)

        upstream.send = counted
        return upstream

    monkeypatch.setattr(viewer_proxy, "connect", recording)
    alice = log_in("big-alice")
    with view_socket(base, alice) as ws:
        assert isinstance(ws.recv(timeout=10.0), bytes)
        ws.send(b"\0" * (limit + 1))
        received_until_closed(ws, timeout_s=5.0)
        assert ws.close_code == 1009
    assert all(size <= limit for size in forwarded)


@pytest.fixture(scope="module")
def scene(served, viewer):
    """The scene of one browser's view: each view's scene is its own, drawn only while it is connected."""
    base, app = served
    token = login(base, "scene-watcher")
    try:
        with ViewClient(base, token, viewer) as view:
            yield view.scene
    finally:
        with contextlib.suppress(Exception):
            app.state.desk.logout(token)


def test_the_model_follows_the_robot_state(served, scene):
    _, app = served
    runtime = app.state.runtime
    states = []
    unsubscribe = runtime.feed.subscribe(Topic.STATE, states.append)
    try:
        runtime.teleop.head(0.6, 0.1, 0.3)
        reached = wait_for(lambda: states and abs(states[-1].joints_rad["HeadYaw"] - 0.6) < 0.01 and states[-1], 5.0)
        assert reached, "the head did not move"
        t0 = time.monotonic()
        assert wait_for(lambda: abs(scene.joint_configuration()["HeadYaw"] - 0.6) < 0.01, 1.0)
        assert time.monotonic() - t0 < 1.0
        for name in ("HeadPitch", "KneePitch", "RShoulderPitch"):
            assert scene.joint_configuration()[name] == pytest.approx(states[-1].joints_rad[name], abs=0.02)

        runtime.teleop.jog(0.25, 0.0, 0.3)  # one short jog: the deadman ends it
        assert wait_for(lambda: states and states[-1].base_odometry["x_m"] > 0.02, 5.0), "the base did not move"
        time.sleep(1.0)  # moved and stopped
        x, y, yaw = scene.base_pose()
        odometry = states[-1].base_odometry
        assert (x, y, yaw) == pytest.approx((odometry["x_m"], odometry["y_m"], odometry["theta_rad"]), abs=0.01)
    finally:
        unsubscribe()
        runtime.teleop.head(0.0, 0.0, 0.3)


def test_the_plan_shows_the_target_and_a_ghost_of_the_reach_preview(served, viewer, scene):
    _, app = served
    assert app.state.runtime.machine is None  # no session: nothing but this test's plans reach the view
    T = base_pose_matrix(scene.state)
    grasp = ik_record(0.041)
    plan = PlanInfo(
        session_id="s1",
        status="running",
        mode=RunMode.STEP,
        running_phase=Phase.REACH,
        target_base_m=[0.9, -0.1, 0.8],
        preview_pending=True,
        preview={
            "hand": "right",
            "target_base_m": [0.9, -0.1, 0.8],
            "pregrasp": grasp,
            "grasp": grasp,
            "lift": grasp,
            "com_margin_required_m": 0.04,
        },
    )
    viewer._keep(Topic.PLAN, plan)
    assert wait_for(lambda: scene.ghost_base.visible, 2.0)
    # The balance under the ghost: its CoM on the floor, inside the triangle the margin leaves.
    assert scene.com.visible
    assert np.asarray(scene.com.position) == pytest.approx((0.049, -0.01, 0.01), abs=1e-6)
    corners = np.asarray(scene.support.points)[:, 0, :2]
    assert corners.max(axis=0)[0] == pytest.approx(0.09 - 0.04, abs=1e-6)  # the front wheels' line, 4 cm in
    assert scene.target.visible
    assert np.asarray(scene.target.position) == pytest.approx((T @ [0.9, -0.1, 0.8, 1.0])[:3], abs=1e-3)
    assert np.asarray(scene.ghost_base.position) == pytest.approx((T @ [0.1, 0.0, 0.0, 1.0])[:3], abs=0.02)
    viewer._keep(Topic.PLAN, PlanInfo())
    assert wait_for(lambda: not scene.ghost_base.visible and not scene.target.visible, 2.0)


def test_the_planned_base_path_is_drawn_on_the_floor_and_cleared_when_the_base_stands(served, viewer, scene):
    T = base_pose_matrix(scene.state)
    path = [[0.0, 0.0], [1.2, 0.3], [1.5, 0.45]]
    viewer._keep(Topic.PLAN, PlanInfo(session_id="s1", running_phase=Phase.APPROACH, base_path_base_m=path))
    assert wait_for(lambda: scene.path is not None, 2.0), "no path drawn"
    segments = np.asarray(scene.path.points)
    assert segments.shape == (2, 2, 3)  # two segments, each from one waypoint to the next
    assert segments[0, 1] == pytest.approx((T @ [1.2, 0.3, 0.01, 1.0])[:3], abs=1e-3)
    assert segments[1, 1] == pytest.approx((T @ [1.5, 0.45, 0.01, 1.0])[:3], abs=1e-3)
    viewer._keep(Topic.PLAN, PlanInfo(session_id="s1", running_phase=Phase.REACH))
    assert wait_for(lambda: scene.path is None, 2.0)


def test_a_depth_cloud_replaces_the_previous_one(served, viewer, scene):
    first = DepthCloud("top", 1.0, np.zeros((10, 3), np.float32), np.zeros((10, 3), np.uint8))
    second = DepthCloud("top", 2.0, np.ones((4, 3), np.float32), np.full((4, 3), 200, np.uint8))
    viewer._keep(Topic.CLOUD, first)
    assert wait_for(lambda: scene.cloud is not None and len(scene.cloud.points) == 10, 2.0)
    viewer._keep(Topic.CLOUD, second)
    assert wait_for(lambda: len(scene.cloud.points) == 4, 2.0)
    assert np.asarray(scene.cloud.points, dtype=float) == pytest.approx(np.ones((4, 3)))


def mapped_object(object_id: int, label: str, point: list[float], is_target: bool = False) -> MappedObjectRecord:
    return MappedObjectRecord(
        object_id=object_id,
        label=label,
        point_odom_m=point,
        uncertainty_m=0.02,
        first_seen_s=1.0,
        last_seen_s=5.0,
        score=0.6,
        looks=2,
        misses=0,
        is_target=is_target,
    )


def test_the_world_map_is_drawn_and_each_snapshot_replaces_the_last(served, viewer, scene):
    snapshot = MapSnapshot(
        time_s=5.0,
        objects=[
            mapped_object(1, "Bottle", [1.5, 0.1, 0.86], is_target=True),
            mapped_object(2, "Mug", [1.4, -0.3, 0.8]),
        ],
        surface=MappedSurfaceRecord(
            height_m=0.76, uncertainty_m=0.01, seen_min_xy_m=[1.2, -0.5], seen_max_xy_m=[1.8, 0.4]
        ),
        obstacles=[MappedObstacleRecord(point_odom_m=[1.1, 0.6], source="security distance", time_s=4.0)],
    )
    viewer._keep(Topic.MAP, snapshot)
    assert wait_for(lambda: len(scene.map_nodes) == 2 + 1 + 1, 2.0), "the map was not drawn"
    markers = {n.name: n for n in scene.map_nodes}
    assert np.asarray(markers["/map/objects/1"].position) == pytest.approx((1.5, 0.1, 0.86))
    assert tuple(markers["/map/objects/1"].color) == MAP_TARGET_RGB
    assert np.asarray(markers["/map/surface"].position)[2] == pytest.approx(0.76 - 0.01)
    # Every obstacle one post of points, in one cloud (viser keeps a cloud's points in float16).
    posts = np.asarray(markers["/map/obstacles"].points, dtype=float)
    assert np.allclose(posts[:, :2], (1.1, 0.6), atol=2e-3)
    assert posts[:, 2].max() == pytest.approx(MAP_OBSTACLE_HEIGHT_M, abs=2e-3)
    viewer._keep(Topic.MAP, MapSnapshot(time_s=6.0))
    assert wait_for(lambda: scene.map_nodes == [], 2.0), "an empty map still shows the old objects"


@pytest.mark.slow
def test_a_browser_sees_the_view_after_logging_in_and_its_panel_commands_as_that_login(served, viewer):
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        pytest.skip("no Chromium here")
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By

    base, app = served
    options = Options()
    options.binary_location = str(CHROMIUM)
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader"):
        options.add_argument(arg)
    options.add_argument("--window-size=800,600")
    before = set(viewer.server.get_clients())
    driver = webdriver.Chrome(options=options, service=Service(str(CHROMEDRIVER)))
    try:
        driver.set_page_load_timeout(20)
        driver.set_script_timeout(20)
        driver.get(base + "/view/")
        assert driver.current_url == base + "/"  # not logged in: sent to the login page, no view
        assert not set(viewer.server.get_clients()) - before
        # Log in as the app page does (its login call, from this browser): the server sets the httpOnly cookie.
        login_reply = driver.execute_script(
            "return fetch('/api/login', {method: 'POST', headers: {'content-type': 'application/json'},"
            " body: JSON.stringify({token: arguments[0], name: 'alice'})}).then((r) => r.json())",
            TOKEN,
        )
        alice = login_reply["session_token"]
        driver.get(base + "/view/")
        assert wait_for(lambda: set(viewer.server.get_clients()) - before, 15.0), "the page did not connect"
        (client_id,) = set(viewer.server.get_clients()) - before
        assert wait_for(lambda: driver.find_elements(By.TAG_NAME, "canvas"), 10.0), "no 3D canvas"
        panel = wait_for(lambda: viewer.panel(client_id), 5.0)
        assert panel is not None
        # The socket was let in with the browser's cookie: that login is the panel's, from the start.
        assert panel.session_token() == alice == viewer.session_of(client_id)
        assert not panel.estop.disabled and not panel.pick_by_click.disabled and "alice" in panel.who.content

        refusals = []
        shown = panel.error
        panel.error = lambda label, error: (refusals.append(f"{label}: {error}"), shown(label, error))
        runtime = app.state.runtime
        desk = app.state.desk
        # Logged in but not in control: commanding is refused; stopping is not.
        panel.run("start step-through session", "control", panel._start_step)
        assert runtime.machine is None
        assert len(refusals) == 1 and "take control" in refusals[-1]
        assert panel.run("E-STOP", "login", panel._estop).startswith("stopped")
        assert wait_for(lambda: runtime.link.latest_state().stopped, 3.0)
        panel.run("take control", "login", panel._take_control)
        holder = desk.controller()
        assert holder is not None and holder.name == "alice"
        panel.run("release stop", "control", runtime.safety.release_stop)
        assert len(refusals) == 1
        assert wait_for(lambda: not runtime.link.latest_state().stopped, 3.0)
        # Every command asks the desk again: after the logout, even the e-stop button is refused.
        desk.logout(alice)
        assert panel.run("E-STOP", "login", panel._estop) is None
        assert len(refusals) == 2 and "log in" in refusals[-1]
        assert not runtime.link.latest_state().stopped
        assert wait_for(lambda: client_id not in viewer.server.get_clients(), 3.0), "the view outlived its login"
    finally:
        driver.quit()
    assert wait_for(lambda: client_id not in viewer.server.get_clients(), 10.0)


def test_closing_stops_the_viewer_and_frees_its_port(served, viewer):
    base, _ = served
    port = viewer.port
    viewer.close()
    viewer.close()  # again: nothing happens
    with pytest.raises(ConnectionRefusedError), socket.create_connection(("127.0.0.1", port), timeout=2.0):
        pass
    with socket.socket() as s:  # and it can be bound again
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
    assert httpx.get(base + "/view/", timeout=10.0).status_code == 404
    assert httpx.get(base + "/api/health", timeout=10.0).status_code == 200  # the app goes on
