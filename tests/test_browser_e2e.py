"""The operator app end to end: a headless Chromium on the app's pages, the simulated Pepper behind them.

One app (uvicorn on a free loopback port, the simulator 3x faster than the clock, grasp and perception
defaults) and one browser serve the whole module; a second browser joins for the two-operator test.
Each test checks what the page shows against what the API reports and what the robot did. Tests that
start a grasp session with the default perception run the embedded SSD detector (`needs_model`).
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Iterator

import pytest

from backend.app.viewer_proxy import SESSION_COOKIE
from backend.geometry.transforms import wrap_angle
from tests.support.browser import (
    OperatorPage,
    Served,
    ViewPage,
    browser_settings,
    browser_test_marks,
    chromium,
    quiet_robot,
    served,
    wait_until,
)

pytest.importorskip("selenium")
pytest.importorskip("uvicorn")

pytestmark = browser_test_marks()

from selenium.webdriver.common.action_chains import ActionChains  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import Select  # noqa: E402

OPERATOR = "alice"
ORACLE_PERCEPTION = {"detector": "sim-oracle", "depth_top": "sim-oracle", "depth_bottom": "sim-oracle"}
ESTOP_WITHIN_S = 1.0


@pytest.fixture(scope="module")
def server():
    with served(browser_settings()) as app:
        yield app


@pytest.fixture(scope="module")
def browser():
    with chromium() as driver:
        yield driver


@pytest.fixture
def page(server: Served, browser) -> OperatorPage:
    return OperatorPage(browser, server.base)


@pytest.fixture
def operator(server: Served, page: OperatorPage) -> OperatorPage:
    """Alice's page, in control of a robot that is still, unstopped and runs no session."""
    quiet_robot(server.runtime)
    page.in_control(OPERATOR)
    page.wait(lambda _: page.el("status").get_attribute("data-stopped") == "false", 5.0, "the page shows a stop")
    page.clear_toasts()
    return page


def start_session(page: OperatorPage, server: Served, button: str, mode: str) -> str:
    page.click(button)
    plan = wait_until(lambda: (p := server.watcher.plan())["status"] == "running" and p, 10.0)
    assert plan["mode"] == mode
    page.wait_text("session-info", plan["session_id"])
    return plan["session_id"]


def theta(server: Served) -> float:
    return server.watcher.state()["base_odometry"]["theta_rad"]


# -- logging in and watching ---------------------------------------------------------------------------


def test_a_wrong_token_shows_an_error_and_the_right_one_shows_the_panel(server: Served, page: OperatorPage):
    page.log_out()
    page.open()
    page.wait_shown("login")
    assert not page.el("panel").is_displayed() and not page.el("estop").is_displayed()
    # The name field starts empty ("operator" only as its placeholder): a name typed in is the whole name.
    name = page.el("login-name")
    assert name.get_attribute("value") == "" and name.get_attribute("placeholder") == "operator"

    page.log_in(OPERATOR, token="not-the-token")
    page.wait_text("login-error", "wrong token")
    assert not page.el("panel").is_displayed()

    page.log_in(OPERATOR)
    page.wait_shown("panel")
    page.wait_hidden("login")
    assert page.el("estop").is_displayed()  # the e-stop is there for anyone logged in
    page.wait_text("whoami", f"{OPERATOR} · watching")
    assert page.el("login-error").text == ""


def test_log_out_ends_the_login_at_once_and_shows_the_form(server: Served, page: OperatorPage):
    page.logged_in_as(OPERATOR)
    page.click("logout")
    page.wait_shown("login")
    page.wait_text("login-error", "Logged out")
    assert not page.el("logout").is_displayed() and not page.el("panel").is_displayed()
    assert page.fetch("GET", "/api/control")["status"] == 401
    page.log_in(OPERATOR)  # the name is free again at once
    page.wait_shown("panel", 20.0)


def test_a_logged_in_operator_sees_a_live_camera_image_and_the_robot_state_advancing(server, page):
    page.logged_in_as(OPERATOR)
    page.wait(
        lambda d: d.execute_script("return document.getElementById('camera').naturalWidth") == 320,
        15.0,
        "no 320 px wide camera image",
    )
    camera = page.el("camera")
    assert camera.get_attribute("data-width-px") == "320" and camera.get_attribute("data-height-px") == "240"
    assert camera.get_attribute("data-camera") in ("top", "bottom")
    page.wait_text("camera-info", "320×240 px")

    first = page.wait(lambda _: page.robot_time_s(), 10.0, "the state line shows no robot time")
    later = page.wait(lambda _: (t := page.robot_time_s()) is not None and t > first + 0.5 and t, 10.0)
    assert later > first
    assert "base x" in page.el("status").text
    assert page.el("status").get_attribute("data-stopped") == "false"


# -- the 3D view -----------------------------------------------------------------------------------------


# Records, in the 3D view's page, the scene nodes viser's websocket worker hands it (each as "type name"): what
# this browser was told to draw. Installed before the page's own scripts run.
RECORD_SCENE_NODES_JS = """
(() => {
  const Native = window.Worker;
  window.__sceneNodes = [];
  window.Worker = class extends Native {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (event) => {
        const data = event.data;
        if (!data || data.type !== "message_batch") return;
        for (const m of data.messages) {
          if (m && typeof m.name === "string") window.__sceneNodes.push(`${m.type} ${m.name}`);
        }
      });
    }
  };
})();
"""


@contextlib.contextmanager
def view_window(page: OperatorPage, server: Served) -> Iterator[ViewPage]:
    """The 3D view in a second window of the page's browser (its login cookie); closed after."""
    viewer = server.extra("Viewer")
    assert viewer is not None, "the app runs no 3D view"
    control = page.driver.current_window_handle
    page.driver.switch_to.new_window("window")
    window = page.driver.current_window_handle
    page.driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": RECORD_SCENE_NODES_JS})
    view = ViewPage(page.driver, server.base, viewer)
    try:
        view.open()
        yield view
    finally:
        page.driver.switch_to.window(window)
        page.driver.close()
        page.driver.switch_to.window(control)
    wait_until(lambda: not view.connected(), 15.0, message="the closed view stayed connected")


def session_cookie(page: OperatorPage) -> str:
    """The browser's login (the httpOnly cookie, which WebDriver can read and the page cannot)."""
    return page.driver.get_cookie(SESSION_COOKIE)["value"]


def test_the_3d_view_needs_the_app_login_and_loads_through_the_apps_port(server: Served, page: OperatorPage):
    page.log_out()
    page.driver.get(server.base + "/view/")
    page.wait(lambda d: d.current_url == server.base + "/", 10.0, "the view did not send the browser to log in")
    page.wait_shown("login")

    page.logged_in_as(OPERATOR)
    assert page.el("view-link").get_attribute("href") == server.base + "/view/"
    with view_window(page, server) as view:
        assert page.driver.current_url.startswith(server.base + "/view/")  # the app's own port
        # The panel acts as the login its socket was opened with: this browser's.
        assert view.panel.session_token() == session_cookie(page)
        assert f"Logged in as **{OPERATOR}**" in view.panel.who.content
        assert not view.panel.estop.disabled


def test_the_3d_views_buttons_act_for_its_own_operator_only(server: Served, operator: OperatorPage):
    with view_window(operator, server) as alice_view, chromium() as driver:
        bob = OperatorPage(driver, server.base)
        bob.logged_in_as("bob")
        try:
            _bob_speaks_for_bob(server, alice_view, bob, driver)
        finally:
            bob.log_out()  # names are unique among live logins: a later test's bob must not find this one


def _bob_speaks_for_bob(server: Served, alice_view, bob: OperatorPage, driver) -> None:
    """Bob, watching, opens the 3D view in his own browser: its buttons act as bob, never as alice."""
    bob_view = ViewPage(driver, server.base, alice_view.viewer)
    bob_view.open()
    assert bob_view.panel.session_token() == session_cookie(bob) != alice_view.panel.session_token()

    alice_view.press("E-STOP")
    wait_until(lambda: server.runtime.link.latest_state().stopped, 3.0, message="alice's E-STOP did not stop")
    # Bob's buttons speak for bob, who watches: the stop stays, and control stays with alice.
    bob_view.press("release stop")
    bob_view.wait_notification(f"{OPERATOR} controls the robot; you are watching")
    bob_view.press("take control")
    bob_view.wait_notification("take over explicitly")
    assert server.runtime.link.latest_state().stopped
    assert server.watcher.get("/api/control")["controller"] == OPERATOR

    alice_view.press("release stop")
    wait_until(lambda: not server.runtime.link.latest_state().stopped, 3.0, message="alice could not release")


def test_logging_out_on_the_control_page_closes_the_3d_view_within_2_s(server: Served, page: OperatorPage):
    page.logged_in_as(OPERATOR)
    control = page.driver.current_window_handle
    with view_window(page, server) as view:
        connected = set(view.viewer.server.get_clients())
        page.driver.switch_to.window(control)
        t0 = time.monotonic()
        page.click("logout")
        wait_until(lambda: not view.connected(), 3.0, message="the view stayed connected after the logout")
        assert time.monotonic() - t0 < 2.0
        page.wait_shown("login")
        time.sleep(2.0)  # viser's page keeps reconnecting: without a login, every try is refused
        assert not set(view.viewer.server.get_clients()) - connected
    page.logged_in_as(OPERATOR)


# -- picking the target by a click --------------------------------------------------------------------------


def choose_camera(page: OperatorPage, camera: str) -> None:
    Select(page.centre(page.wait_enabled("camera-select"))).select_by_value(camera)
    page.wait(
        lambda d: (
            page.el("camera").get_attribute("data-camera") == camera
            and d.execute_script("return document.getElementById('camera').naturalWidth") == 320
        ),
        10.0,
        f"the page shows no {camera} camera image",
    )


def click_camera_image(page: OperatorPage, u_fraction: float, v_fraction: float) -> list[dict]:
    """Click the camera image at a fraction of its size; the bodies the page posted to /api/target/pixel."""
    page.driver.execute_script(
        """
        window.__pixelPosts = [];
        window.__plainFetch = window.__plainFetch || window.fetch;
        window.fetch = (url, init) => {
          if (String(url).endsWith("/api/target/pixel")) window.__pixelPosts.push(JSON.parse(init.body));
          return window.__plainFetch(url, init);
        };
        """
    )
    try:
        image = page.centre(page.el("camera"))
        width, height = image.size["width"], image.size["height"]
        offset = (round(width * (u_fraction - 0.5)), round(height * (v_fraction - 0.5)))  # from the centre
        page.clear_toasts()
        ActionChains(page.driver).move_to_element_with_offset(image, *offset).click().perform()
        page.wait(lambda d: d.execute_script("return window.__pixelPosts.length"), 5.0, "the page posted no pixel")
        page.wait(
            lambda _: any("Target set at" in t for t in page.toasts("success")) or page.toasts("error"),
            15.0,
            "no answer to the pick",
        )
        return page.driver.execute_script("return window.__pixelPosts")
    finally:
        page.driver.execute_script("window.fetch = window.__plainFetch")


@pytest.mark.needs_model
def test_a_click_on_the_camera_image_picks_the_target(server: Served, operator: OperatorPage):
    """The bottom camera's lower middle: the floor (or the support plane) just ahead, in any pose."""
    page = operator
    start_session(page, server, "start-step", "step")
    assert server.watcher.plan()["target_base_m"] is None
    choose_camera(page, "bottom")
    posts = click_camera_image(page, 0.5, 0.85)
    assert posts == [{"camera": "bottom", "u_px": pytest.approx(160, abs=3), "v_px": pytest.approx(204, abs=3)}]
    page.wait_toast("success", "Target set at")

    plan = server.watcher.plan()
    # What stands out there is the target, tracked by its looks; where nothing does, the point clicked.
    assert plan["target_base_m"] is not None and plan["target_source"] in ("click", "operator")
    assert 0.0 < plan["target_uncertainty_m"] < 5.0
    x, y, z = plan["target_base_m"]
    assert 0.05 < x < 5.0 and abs(y) < 5.0 and 0.0 <= z <= 1.6
    page.wait(lambda _: "not found yet" not in page.el("session-info").text, 3.0, "the page shows no target")


@pytest.mark.needs_model
def test_a_click_on_an_object_cut_off_by_the_image_edge_never_targets_beyond_it(server: Served, operator: OperatorPage):
    """At the start pose of the default world (trial 0) a cabinet stands about 1.3 m ahead; the top camera
    sees its upper part, which the detector boxes down to the image's bottom edge, where the cabinet does
    not stand. The app looks lower at what was clicked; it places the object from a box that shows its foot,
    or refuses the pick with the reason: it never sets a target far behind the object."""
    page = operator
    odometry = server.watcher.state()["base_odometry"]
    if max(abs(odometry["x_m"]), abs(odometry["y_m"]), abs(odometry["theta_rad"])) > 0.01:
        pytest.skip("the robot has left its start pose (run this test before the ones that move it)")
    start_session(page, server, "start-step", "step")
    choose_camera(page, "top")
    click_camera_image(page, 0.5, 0.85)
    page.wait(lambda _: page.toasts("error") or server.watcher.plan()["target_base_m"], 10.0, "no answer to the pick")
    target = server.watcher.plan()["target_base_m"]
    if target is None:
        assert any("cut off" in t or "outside what Pepper" in t for t in page.toasts("error")), page.toasts("error")
    else:
        x, y, _ = target
        assert (x**2 + y**2) ** 0.5 < 2.0  # at the cabinet, not beyond it


# -- stepping through a session ------------------------------------------------------------------------------


@pytest.mark.needs_model
def test_run_next_steps_the_search_phase_on_the_robot(server: Served, operator: OperatorPage):
    page = operator
    theta_before = theta(server)
    start_session(page, server, "start-step", "step")
    page.wait_phase("search", ("next",), 5.0)
    page.wait(lambda _: "(search)" in page.el("run-next").text and page.el("run-next").is_enabled(), 5.0)

    page.click("run-next")
    page.wait_phase("search", ("running",), 5.0)
    assert server.watcher.plan()["running_phase"] == "search"
    page.wait(lambda _: not page.el("run-next").is_enabled(), 3.0, "run-next stays enabled while a phase runs")

    outcome = page.wait_phase("search", ("succeeded", "failed"), 60.0)
    plan = server.watcher.plan()
    assert plan["running_phase"] is None
    assert [(r["phase"], r["outcome"]) for r in plan["phases"]] == [("search", outcome)]
    if outcome == "succeeded":
        assert plan["next_phase"] == "approach"
        path = plan["base_path_base_m"]  # the way in that the 3D view draws: here, the stand-off, the stance
        assert path[0] == [0.0, 0.0] and len(path) in (2, 3)
        target_xy = plan["target_base_m"][:2]
        assert math.dist(path[-1], target_xy) < 0.6, "the stance is not beside the target"
        page.wait_phase("approach", ("next",), 3.0)
        page.wait_toast("success", "search: succeeded")
        # The map shows what the search saw: the bottle, as the target; a click on it makes it the target.
        page.wait(lambda _: "target #" in page.el("map-info").text, 5.0, "the map panel shows no target")
        drawn = json.loads(page.el("map").get_attribute("data-objects"))
        (target,) = [o for o in server.watcher.get("/api/map")["objects"] if o["is_target"]]
        (spot,) = [o for o in drawn if o["id"] == target["object_id"]]
        canvas = page.el("map")
        width_px, height_px = int(canvas.get_attribute("width")), int(canvas.get_attribute("height"))
        scale = canvas.size["width"] / width_px  # CSS pixels per canvas pixel; offsets are from the centre
        offset = (round((spot["u"] - width_px / 2) * scale), round((spot["v"] - height_px / 2) * scale))
        page.clear_toasts()
        ActionChains(page.driver).move_to_element_with_offset(canvas, *offset).click().perform()
        page.wait_toast("success", f"mapped object #{target['object_id']}")
        picked = server.watcher.plan()["target_base_m"]
        assert math.dist(picked[:2], target_xy) < 0.05  # where the map had it, in the robot frame
    turned = wrap_angle(theta(server) - theta_before)
    assert abs(turned) > 0.05, f"the base did not turn ({turned:.3f} rad)"


def test_the_3d_view_draws_the_map_a_search_made(server: Served, operator: OperatorPage):
    page = operator
    control = page.driver.current_window_handle
    with view_window(page, server) as view:
        window = view.driver.current_window_handle

        def nodes() -> list[str]:
            view.driver.switch_to.window(window)
            try:
                return view.driver.execute_script("return window.__sceneNodes || []")
            finally:
                view.driver.switch_to.window(control)

        assert any("/robot" in n for n in nodes()), "the view's scene nodes were not recorded"
        start_session(page, server, "start-step", "step")
        page.wait_phase("search", ("next",), 5.0)
        page.click("run-next")
        assert page.wait_phase("search", ("succeeded", "failed"), 90.0) == "succeeded"
        mapped = server.watcher.get("/api/map")
        (target,) = [o for o in mapped["objects"] if o["is_target"]]
        assert mapped["obstacles"], "the lasers mapped nothing"
        # The browser was told to draw the target's marker with its uncertainty, and the obstacles.
        marker = f"/map/objects/{target['object_id']}"
        wanted = (marker, f"{marker}/sigma", "/map/obstacles")
        wait_until(
            lambda: all(any(n.endswith(" " + w) for n in nodes()) for w in wanted),
            15.0,
            message="the 3D view was not sent the map",
        )


# -- the e-stop --------------------------------------------------------------------------------------------


def stopped_within(server: Served, seconds: float, t0: float) -> float:
    def still() -> bool:
        s = server.watcher.state()
        return s["stopped"] and not s["base_moving"]

    wait_until(still, 3.0, message="the robot did not stop")
    took = time.monotonic() - t0
    assert took < seconds, f"the robot took {took:.2f} s to stop"
    return took


def release_works(server: Served, page: OperatorPage) -> None:
    page.wait_shown("stopped-banner", 3.0)
    assert page.el("status").get_attribute("data-stopped") == "true" and "STOPPED" in page.el("status").text
    page.wait_toast("warn", "Stopped (")
    page.click("release")
    page.wait_toast("success", "Stop released")
    assert not server.watcher.state()["stopped"]
    page.wait_hidden("stopped-banner", 3.0)


def test_escape_stops_a_held_jog_and_release_lets_the_robot_move_again(server: Served, operator: OperatorPage):
    page = operator
    jog = page.centre(page.wait_enabled("jog-turn-left"))
    hold = ActionChains(page.driver).click_and_hold(jog)
    hold.perform()
    try:
        wait_until(lambda: server.watcher.state()["base_moving"], 3.0, message="the held jog did not move the base")
        t0 = time.monotonic()
        ActionChains(page.driver).send_keys(Keys.ESCAPE).perform()
        stopped_within(server, ESTOP_WITHIN_S, t0)
    finally:
        ActionChains(page.driver).release().perform()
    release_works(server, page)

    # Released: a jog moves the base again.
    ActionChains(page.driver).click_and_hold(page.el("jog-turn-left")).perform()
    try:
        wait_until(lambda: server.watcher.state()["base_moving"], 3.0, message="no motion after the release")
    finally:
        ActionChains(page.driver).release().perform()
    wait_until(lambda: not server.watcher.state()["base_moving"], 3.0, message="the base went on after the jog")


@pytest.mark.needs_model
def test_the_estop_button_stops_a_running_phase(server: Served, operator: OperatorPage):
    page = operator
    start_session(page, server, "start-step", "step")
    page.click("run-next")

    def moving() -> bool:
        return server.watcher.plan()["running_phase"] == "search" and server.watcher.state()["base_moving"]

    wait_until(moving, 30.0, period_s=0.05, message="the search never moved the base")
    t0 = time.monotonic()
    page.el("estop").click()
    stopped_within(server, ESTOP_WITHIN_S, t0)

    page.wait_phase("search", ("failed",), 10.0)
    plan = wait_until(lambda: (p := server.watcher.plan())["status"] != "running" and p, 10.0)
    assert plan["status"] == "stopped"
    assert plan["phases"][-1]["phase"] == "search" and plan["phases"][-1]["cause"] == "stopped_by_operator"
    release_works(server, page)


# -- autonomous ---------------------------------------------------------------------------------------------


def test_an_autonomous_session_started_from_the_page_lifts_the_bottle(server: Served, operator: OperatorPage):
    """The operator switches perception to the simulator's oracle (true boxes and depth, through the
    config API) so that the run is fast and deterministic, names the class to fetch, then presses Start
    autonomous."""
    page = operator
    before = {key: getattr(server.runtime.settings.perception, key) for key in ORACLE_PERCEPTION}
    changed = page.fetch("PATCH", "/api/config", {"section": "perception", "values": ORACLE_PERCEPTION})
    assert changed["status"] == 200, changed
    try:
        # The "Fetch" field completes with the classes of the detector the page found at its start (the SSD's).
        page.wait(
            lambda d: (
                {"Bottle", "Mug", "Box"}
                <= {o.get_attribute("value") for o in d.find_elements(By.CSS_SELECTOR, "#target-classes option")}
            ),
            10.0,
            "the Fetch field does not offer the detector's classes",
        )
        page.el("target-label").send_keys("BOTTLE")
        session_id = start_session(page, server, "start-autonomous", "autonomous")
        assert server.watcher.plan()["target"] == {"label": "Bottle", "text": None}
        page.wait_text("session-target", "Bottle")
        page.wait(
            lambda _: page.phase_state("lift") == "succeeded" or server.watcher.plan()["status"] != "running",
            90.0,
            "the session did not end within 90 s",
        )
        plan = server.watcher.plan()
        assert plan["session_id"] == session_id
        assert plan["status"] == "succeeded", [(r["phase"], r["outcome"], r["message"]) for r in plan["phases"]]
        assert (plan["phases"][-1]["phase"], plan["phases"][-1]["outcome"]) == ("lift", "succeeded")
        page.wait_phase("lift", ("succeeded",), 5.0)
        page.wait(
            lambda _: page.el("session-info").find_element(By.CSS_SELECTOR, ".badge").text == "succeeded",
            5.0,
            "the session's status on the page is not succeeded",
        )
        page.wait_toast("success", "Session succeeded")
        assert not page.el("run-next").is_enabled() and page.el("start-autonomous").is_enabled()
    finally:
        restored = page.fetch("PATCH", "/api/config", {"section": "perception", "values": before})
        assert restored["status"] == 200, restored


# -- two operators -------------------------------------------------------------------------------------------

WATCHING_BUTTONS = ("start-step", "start-autonomous", "run-next", "release", "hand-open", "jog-forward", "head-yaw")


def test_a_second_operator_cannot_command_until_taking_over_explicitly(server: Served, operator: OperatorPage):
    alice = operator
    with chromium() as driver:
        bob = OperatorPage(driver, server.base)
        bob.open()
        bob.log_in("bob")
        bob.wait_shown("panel", 20.0)
        bob.wait_text("control-status", f"{OPERATOR} controls the robot; you are watching")
        assert not bob.el("take-control").is_displayed() and bob.el("take-over").is_displayed()
        for button in WATCHING_BUTTONS:
            assert not bob.el(button).is_enabled(), f"{button} is enabled for a watcher"

        # A command sent anyway is refused with the reason, and nothing changes.
        bob.force_click("hand-open")
        bob.wait_toast("error", f"{OPERATOR} controls the robot")
        assert server.watcher.get("/api/control")["controller"] == OPERATOR
        refused = bob.fetch("POST", "/api/sessions", {"mode": "step"})
        assert refused["status"] == 403 and OPERATOR in refused["body"]["detail"]

        # Taking over is explicit: a confirm, then the control moves, and the desk logs it.
        bob.press(bob.el("take-over"))
        assert OPERATOR in bob.accept_confirm()
        bob.wait_text("control-status", "You (bob) control the robot")
        bob.wait_toast("warn", f"You took control over from {OPERATOR}")
        assert server.desk.log[-1]["action"] == "taken over" and server.desk.log[-1]["previous"] == OPERATOR
        bob.wait_enabled("hand-open")
        bob.wait_enabled("start-step")

        # Alice's page sees it at its next control poll and stops offering commands.
        alice.wait_text("control-status", "bob controls the robot; you are watching", 5.0)
        alice.wait(lambda _: not alice.el("start-step").is_enabled(), 3.0, "alice's page still offers commands")
        alice.force_click("hand-close")
        alice.wait_toast("error", "bob controls the robot")
        assert f"{OPERATOR} · watching" in alice.el("whoami").text

        bob.click("release-control")
        bob.wait_text("control-status", "Nobody controls the robot")
    alice.in_control(OPERATOR)
