"""The 3D view: served through the app's own port at /view/, live from the robot's state, gated by the
session token for commands, and gone (its port free) once closed.

The app runs for real here (uvicorn on a free loopback port, the simulated Pepper behind it); the
browser tests drive a headless Chromium against it.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

pytest.importorskip("viser")
pytest.importorskip("uvicorn")

import uvicorn  # noqa: E402
from starlette.routing import Mount  # noqa: E402

from backend.app.runtime import FramePacket, encode_jpeg  # noqa: E402
from backend.app.schemas import CameraFrameInfo, DetectionInfo, PlanInfo  # noqa: E402
from backend.app.server import create_app  # noqa: E402
from backend.app.viewer import (  # noqa: E402
    FRUSTUM_SCALE,
    Viewer,
    annotate,
    base_pose_matrix,
    frustum_extent,
    phase_markdown,
    pixel_on_frustum,
    ray_meets_height,
    start_viser_server,
    stop_viser_server,
    vertical_fov,
)
from backend.config import Settings  # noqa: E402
from backend.perception.depth_cloud import DepthCloud  # noqa: E402
from backend.planner.records import FailureCause, Phase, PhaseOutcome, PhaseRecord, RunMode  # noqa: E402

TOKEN = "secret"
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")


def wait_for(condition, timeout_s: float, period_s: float = 0.02):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(period_s)
    return condition()


@pytest.fixture(scope="module")
def served():
    """The app on a free loopback port: (base URL, the FastAPI app)."""
    settings = Settings()
    settings = settings.model_copy(update={"app": settings.app.model_copy(update={"bus_enabled": False})})
    app = create_app(settings, token=TOKEN)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, name="app-under-test", daemon=True)
    thread.start()
    assert wait_for(lambda: server.started, 60.0, 0.05), "the app did not start"
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}", app
    finally:
        server.should_exit = True
        thread.join(timeout=20.0)


@pytest.fixture(scope="module")
def viewer(served) -> Viewer:
    _, app = served
    viewers = [e for e in app.state.extras if isinstance(e, Viewer)]
    assert len(viewers) == 1
    return viewers[0]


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


def test_the_phase_list_marks_outcomes_the_running_and_the_next_phase():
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
    )
    text = phase_markdown(plan)
    assert "● search succeeded" in text
    assert "■ approach **failed**: lost_target" in text
    assert "▶ refine **running**" in text
    assert "reach **next**" in text
    assert "Reach preview waiting" in text


# -- through the app's port -----------------------------------------------------------------------------


def test_the_viewer_is_served_through_the_apps_own_port(served, viewer):
    base, app = served
    page = httpx.get(base + "/view/", timeout=10.0)
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert "<title>Viser</title>" in page.text
    moved = httpx.get(base + "/view", timeout=10.0)
    assert moved.status_code == 307 and moved.headers["location"] == "/view/"
    extras = httpx.get(base + "/api/extras", timeout=10.0).json()
    assert extras["Viewer"] == {"viewer_port": viewer.port, "path": "/view/"}
    assert viewer.port != int(base.rsplit(":", 1)[1])
    # The proxy's routes come before the pages' static files at "/", which would otherwise answer.
    routes = app.router.routes
    mounts = [i for i, r in enumerate(routes) if isinstance(r, Mount)]
    mine = [i for i, r in enumerate(routes) if getattr(r, "path", "").startswith("/view")]
    assert len(mine) == 5 and (not mounts or max(mine) < min(mounts))


def test_a_websocket_through_the_proxy_carries_the_scene(served):
    import viser
    from websockets.sync.client import connect

    base, _ = served
    protocol = f"viser-v{viser.__version__}"
    with connect(base.replace("http://", "ws://") + "/view", subprotocols=[protocol], open_timeout=10.0) as ws:
        assert ws.subprotocol == protocol
        first = ws.recv(timeout=10.0)
        assert isinstance(first, bytes) and len(first) > 0


def test_the_model_follows_the_robot_state(served, viewer):
    _, app = served
    runtime = app.state.runtime
    states = []
    unsubscribe = runtime.subscribe(lambda topic, message: topic == "state" and states.append(message))
    try:
        runtime.head(0.6, 0.1, 0.3)
        reached = wait_for(lambda: states and abs(states[-1].joints_rad["HeadYaw"] - 0.6) < 0.01 and states[-1], 5.0)
        assert reached, "the head did not move"
        t0 = time.monotonic()
        assert wait_for(lambda: abs(viewer.joint_configuration()["HeadYaw"] - 0.6) < 0.01, 1.0)
        assert time.monotonic() - t0 < 1.0
        for name in ("HeadPitch", "KneePitch", "RShoulderPitch"):
            assert viewer.joint_configuration()[name] == pytest.approx(states[-1].joints_rad[name], abs=0.02)

        runtime.jog(0.25, 0.0, 0.3)  # one short jog: the deadman ends it
        assert wait_for(lambda: states and states[-1].base_odometry["x_m"] > 0.02, 5.0), "the base did not move"
        time.sleep(1.0)  # moved and stopped
        x, y, yaw = viewer.base_pose()
        odometry = states[-1].base_odometry
        assert (x, y, yaw) == pytest.approx((odometry["x_m"], odometry["y_m"], odometry["theta_rad"]), abs=0.01)
    finally:
        unsubscribe()
        runtime.head(0.0, 0.0, 0.3)


def test_the_plan_shows_the_target_and_a_ghost_of_the_reach_preview(served, viewer):
    _, app = served
    assert app.state.runtime.machine is None  # no session: nothing but this test's plans reach the view
    assert wait_for(lambda: viewer.ghost is not None, 10.0), "the preview's model did not load"
    T = base_pose_matrix(viewer._state)
    grasp = {"reached": True, "residual_m": 0.001, "joints_rad": {"RShoulderPitch": 0.2, "base_x": 0.1}}
    plan = PlanInfo(
        session_id="s1",
        status="running",
        mode=RunMode.STEP,
        running_phase=Phase.REACH,
        target_base_m=[0.9, -0.1, 0.8],
        preview_pending=True,
        preview={"hand": "right", "target_base_m": [0.9, -0.1, 0.8], "pregrasp": grasp, "grasp": grasp, "lift": grasp},
    )
    viewer._listen("plan", plan)
    assert wait_for(lambda: viewer._ghost_base.visible, 2.0)
    assert viewer._target.visible
    assert np.asarray(viewer._target.position) == pytest.approx((T @ [0.9, -0.1, 0.8, 1.0])[:3], abs=1e-3)
    assert np.asarray(viewer._ghost_base.position) == pytest.approx((T @ [0.1, 0.0, 0.0, 1.0])[:3], abs=0.02)
    viewer._listen("plan", PlanInfo())
    assert wait_for(lambda: not viewer._ghost_base.visible and not viewer._target.visible, 2.0)


def test_the_planned_base_path_is_drawn_on_the_floor_and_cleared_when_the_base_stands(served, viewer):
    T = base_pose_matrix(viewer._state)
    path = [[0.0, 0.0], [1.2, 0.3], [1.5, 0.45]]
    viewer._listen("plan", PlanInfo(session_id="s1", running_phase=Phase.APPROACH, base_path_base_m=path))
    assert wait_for(lambda: viewer._path is not None, 2.0), "no path drawn"
    segments = np.asarray(viewer._path.points)
    assert segments.shape == (2, 2, 3)  # two segments, each from one waypoint to the next
    assert segments[0, 1] == pytest.approx((T @ [1.2, 0.3, 0.01, 1.0])[:3], abs=1e-3)
    assert segments[1, 1] == pytest.approx((T @ [1.5, 0.45, 0.01, 1.0])[:3], abs=1e-3)
    viewer._listen("plan", PlanInfo(session_id="s1", running_phase=Phase.REACH))
    assert wait_for(lambda: viewer._path is None, 2.0)


def test_a_depth_cloud_replaces_the_previous_one(served, viewer):
    first = DepthCloud("top", 1.0, np.zeros((10, 3), np.float32), np.zeros((10, 3), np.uint8))
    second = DepthCloud("top", 2.0, np.ones((4, 3), np.float32), np.full((4, 3), 200, np.uint8))
    viewer._listen("cloud", first)
    assert wait_for(lambda: viewer._cloud is not None and len(viewer._cloud.points) == 10, 2.0)
    viewer._listen("cloud", second)
    assert wait_for(lambda: len(viewer._cloud.points) == 4, 2.0)
    assert np.asarray(viewer._cloud.points, dtype=float) == pytest.approx(np.ones((4, 3)))


@pytest.mark.slow
def test_a_browser_connects_and_commands_need_the_app_login(served, viewer):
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
        # Log in as the app page does (its login call, from this browser): the server sets the httpOnly cookie.
        driver.get(base + "/api/health")
        status = driver.execute_script(
            "return fetch('/api/login', {method: 'POST', headers: {'content-type': 'application/json'},"
            " body: JSON.stringify({token: arguments[0], name: 'alice'})}).then((r) => r.status)",
            TOKEN,
        )
        assert status == 200
        driver.get(base + "/view/")
        assert wait_for(lambda: set(viewer.server.get_clients()) - before, 15.0), "the page did not connect"
        (client_id,) = set(viewer.server.get_clients()) - before
        assert wait_for(lambda: driver.find_elements(By.TAG_NAME, "canvas"), 10.0), "no 3D canvas"
        panel = wait_for(lambda: viewer.panel(client_id), 5.0)
        assert panel is not None
        # The panel's link image came with the login cookie: the panel knows its operator, the page no token.
        assert wait_for(lambda: not panel.estop.disabled, 15.0), "the app login did not reach the panel"
        assert not panel.pick_by_click.disabled and "alice" in panel.who.content
        assert panel.token.value == ""
        assert panel.relink(wait_s=10.0)  # what "use my app login" does: the browser answers again

        refusals = []
        shown = panel.error
        panel.error = lambda label, error: (refusals.append(f"{label}: {error}"), shown(label, error))
        runtime = app.state.runtime
        desk = app.state.desk
        # A token typed in the field speaks instead; a wrong one disables the controls and is refused.
        panel.token.value = "not-a-session"
        assert panel.estop.disabled and panel.pick_by_click.disabled and "Watching" in panel.who.content
        panel.run("start step-through session", "control", panel._start_step)
        assert runtime.machine is None
        assert len(refusals) == 1 and "log in" in refusals[-1]
        bob = desk.login(TOKEN, "bob")
        panel.token.value = bob.session_token
        assert not panel.estop.disabled and "bob" in panel.who.content
        panel.token.value = ""
        assert "alice" in panel.who.content
        # Logged in but not in control: commanding is refused; stopping is not.
        panel.run("release stop", "control", runtime.release_stop)
        assert len(refusals) == 2 and "take control" in refusals[-1]
        assert panel.run("E-STOP", "login", panel._estop).startswith("stopped")
        assert wait_for(lambda: runtime.latest_state().stopped, 3.0)
        panel.run("take control", "login", panel._take_control)
        holder = desk.controller()
        assert holder is not None and holder.name == "alice"
        panel.run("release stop", "control", runtime.release_stop)
        assert len(refusals) == 2
        assert wait_for(lambda: not runtime.latest_state().stopped, 3.0)
        desk.release(holder.session_token)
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
