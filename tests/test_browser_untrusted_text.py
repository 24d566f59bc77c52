"""HTML and script sent through every field that reaches the 3D view or a page show as text, and never run.

A router joins this app's robot ("pepper", the simulated Pepper, with its 3D view) and "evil": a bare zenoh
session logged in as robot-evil that publishes, under its own keys as the router lets it, a state, a plan
and a map whose strings are HTML that would run script on the app's origin. This app's own feeds carry the
same kind of payload (a plan, a phase's and a session's messages, a fault), and the controller logs in
under a name made of markdown. The robot's e-stop is pressed throughout: the payloads' script would set
`window.__pwned` and release it with the controller's cookie. One headless Chromium is the controller, on
the control page and in the 3D view.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from backend.app.live.feed import Fault, Topic
from backend.app.schemas import PlanInfo
from backend.fleet.router import Router
from backend.mapping.world_map import MappedObjectRecord, MapSnapshot
from backend.planner.records import (
    FailureCause,
    Phase,
    PhaseOutcome,
    PhaseRecord,
    RunMode,
    SessionRecord,
    SessionStatus,
)
from tests.conftest import free_loopback_port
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
from tests.support.fleet import member_settings, router_member, router_settings, write_users

pytest.importorskip("selenium")
pytestmark = browser_test_marks()

PASSWORDS = {"robot-pepper": "password-of-robot-pepper", "robot-evil": "password-of-robot-evil"}
RELEASE = "fetch('/api/estop/release',{method:'POST'})"
CONTROLLER = "ops __bold__"  # markdown in an operator's name (names allow letters, _ . @ -): shown as written


def iframe(tag: str) -> str:
    """Script in an iframe of the app's origin (srcdoc inherits it): the attack on the e-stop."""
    return f'<iframe srcdoc="<script>parent.__pwned=&quot;{tag}&quot;;{RELEASE}</script>"></iframe>'


def img(tag: str) -> str:
    """Script in an image's error handler; short, as the phase list cuts a message at 80 characters."""
    return f"<img src=x onerror=\"__pwned='{tag}'\">"


def phase(session_id: str, seq: int, message: str) -> PhaseRecord:
    return PhaseRecord(
        session_id=session_id,
        seq=seq,
        phase=Phase.SEARCH,
        started_robot_s=1.0,
        started_wall_s=time.time(),
        outcome=PhaseOutcome.FAILED,
        cause=FailureCause.LOST_TARGET,
        message=message,
    )


def forged_plan(session_id: str, status: str, message: str) -> PlanInfo:
    return PlanInfo(
        session_id=session_id,
        status=status,
        mode=RunMode.STEP,
        next_phase=Phase.APPROACH,
        phases=[phase(session_id, 0, message)],
    )


class EvilRobot:
    """Robot "evil" on the router: its liveliness, and a state, plan and map of payloads, sent again and
    again (a subscriber that joins late gets them too)."""

    def __init__(self, session: Any, state: Any) -> None:
        self.session = session
        self.state = state.model_copy(update={"fault": img("evil-fault")})
        self.plan = forged_plan("evil-session", iframe("evil-status"), img("evil-phase"))
        label = MappedObjectRecord(
            object_id=1,
            label=img("evil-label"),
            point_odom_m=[1.0, 0.0, 0.8],
            uncertainty_m=0.02,
            first_seen_s=1.0,
            last_seen_s=2.0,
            score=0.9,
            looks=2,
            misses=0,
            is_target=True,
        )
        self.map = MapSnapshot(time_s=2.0, objects=[label])
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, name="evil-robot", daemon=True)

    def _publish(self) -> None:
        n = 0
        while not self._stop.wait(0.1):
            self.session.put("pepper-grasp/evil/state", self.state.model_dump_json())
            if n % 5 == 0:
                self.session.put("pepper-grasp/evil/plan", self.plan.model_dump_json())
                self.session.put("pepper-grasp/evil/map", self.map.model_dump_json())
            n += 1

    def __enter__(self) -> EvilRobot:
        self._alive = self.session.liveliness().declare_token("pepper-grasp/evil/alive")
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._alive.undeclare()


@dataclass
class Site:
    server: Served
    evil: EvilRobot


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Iterator[Site]:
    port = free_loopback_port()
    users = write_users(tmp_path_factory.mktemp("untrusted"), PASSWORDS)
    with Router(router_settings(users, port)):
        settings = member_settings(port, "pepper", PASSWORDS["robot-pepper"], viewer=True, base=browser_settings())
        with served(settings) as server, router_member(port, "robot-evil", PASSWORDS["robot-evil"]) as session:
            with EvilRobot(session, server.runtime.link.latest_state()) as evil:
                yield Site(server, evil)


@contextlib.contextmanager
def view_window(page: OperatorPage, server: Served) -> Iterator[ViewPage]:
    """The 3D view in a second window of the controller's browser; closed after."""
    control = page.driver.current_window_handle
    page.driver.switch_to.new_window("window")
    view = ViewPage(page.driver, server.base, server.extra("Viewer"))
    try:
        view.open()
        yield view
    finally:
        page.driver.close()
        page.driver.switch_to.window(control)


def page_text(driver: Any) -> str:
    return driver.execute_script("return document.body.textContent")


def no_script_ran(driver: Any, where: str) -> None:
    ran = driver.execute_script(
        "return {pwned: window.__pwned ?? null,"
        " frames: document.querySelectorAll('iframe').length,"
        " images: document.querySelectorAll('img[src=\"x\"]').length}"
    )
    assert ran == {"pwned": None, "frames": 0, "images": 0}, f"markup from the payloads was rendered in {where}"


def shows(driver: Any, text: str, where: str, timeout_s: float = 20.0) -> None:
    wait_until(lambda: text in page_text(driver), timeout_s, 0.2, f"{where} never showed {text!r} as text")


def test_html_and_script_from_every_source_show_as_text_and_never_run(site: Site):
    server, runtime = site.server, site.server.runtime
    assert len(img("evil-phase")) <= 80
    quiet_robot(runtime)
    runtime.safety.estop()  # pressed: the payloads' fetch would release it with the controller's cookie
    with chromium() as driver:
        page = OperatorPage(driver, server.base)
        page.in_control(CONTROLLER)
        with view_window(page, server) as view:
            shows(driver, f"Logged in as {CONTROLLER}; you control the robot.", "the view's login line")
            # This app's own feeds: a plan, a phase's and a session's outcome, a fault.
            runtime.feed.publish(Topic.PLAN, forged_plan("local-session", iframe("local-status"), img("local-phase")))
            shows(driver, iframe("local-status"), "the view's phase list")
            shows(driver, img("local-phase"), "the view's phase list")
            runtime.feed.publish(Topic.PHASE, phase("local-session", 1, iframe("phase-message")))
            ended = SessionRecord(
                id="local-session",
                started_wall_s=time.time(),
                mode=RunMode.STEP,
                robot="sim",
                status=SessionStatus.FAILED,
                message=iframe("session-message"),
            )
            runtime.feed.publish(Topic.SESSION, ended)
            runtime.feed.publish(Topic.FAULT, Fault(img("fault")))
            for payload in (iframe("phase-message"), iframe("session-message"), img("fault")):
                view.wait_notification(payload, 20.0)
            no_script_ran(driver, "the 3D view (this app's feeds)")

            # Another robot's, from its bus keys: this browser picks evil in its own robot menu.
            panel = view.panel
            wait_until(lambda: "evil" in panel.robot.options, 20.0, 0.2, "evil is not in the view's robot menu")
            panel.robot.value = "evil"
            shows(driver, iframe("evil-status"), "the view's phase list of evil")
            shows(driver, img("evil-phase"), "the view's phase list of evil")
            wait_until(lambda: (s := server.extra("Viewer").scene_of(view.client_id)) and s.map_nodes, 20.0)
            time.sleep(1.0)  # the map's label and the frames reach the page too
            no_script_ran(driver, "the 3D view (evil's plan and map)")

        no_script_ran(driver, "the control page")
        # The control page shows evil's plan and state as text, picked in the page's robot picker.
        driver.execute_script("const p = document.getElementById('robot-picker'); p.value = 'evil'; p.onchange();")
        page.wait(lambda _: driver.execute_script("return window.pepperGrasp.robots.remote") == "evil", 20.0)
        for payload in (iframe("evil-status"), img("evil-phase"), img("evil-fault")):
            shows(driver, payload, "the control page showing evil")
        no_script_ran(driver, "the control page showing evil")
        driver.execute_script("localStorage.removeItem('pepper-grasp.robot')")

    assert runtime.link.latest_state().stopped, "the e-stop was released"
    assert server.watcher.state()["stopped"] is True
    runtime.safety.release_stop()
