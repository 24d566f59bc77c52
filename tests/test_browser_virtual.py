"""The control page on a virtual NAOqi Pepper (its own process, over real libqi), driven by headless Chromium.

Connecting switches Autonomous Life off, which leaves the robot resting (motors off), as a real Pepper is.
The page must say so and offer Wake up, which stands the robot up: nothing wakes it but the operator.
"""

from __future__ import annotations

import pytest

from tests.support.browser import OperatorPage, browser_settings, browser_test_marks, chromium

pytest.importorskip("qi")
pytest.importorskip("selenium")
pytest.importorskip("uvicorn")

pytestmark = browser_test_marks()

from backend.benchmarks.serve_bench import TOKEN  # noqa: E402  (the token OperatorPage logs in with)
from backend.served_app import create_app  # noqa: E402
from tests.support.served import serve_app  # noqa: E402

OPERATOR = "alice"
WAKE_WITHIN_S = 60.0  # wakeUp, then the stand-up, over libqi on a machine shared with Chromium
MOTION_BUTTONS = ("start-step", "start-autonomous", "jog-forward", "hand-open", "head-yaw")


@pytest.fixture(scope="module")
def app():
    settings = browser_settings(app={"bus_enabled": False, "viewer_enabled": False})
    application = create_app(settings, robot="virtual", token=TOKEN)
    with serve_app(application, start_timeout_s=120.0) as base:
        application.state.base = base
        yield application


@pytest.fixture(scope="module")
def browser():
    with chromium() as driver:
        yield driver


@pytest.fixture
def operator(app, browser) -> OperatorPage:
    page = OperatorPage(browser, app.state.base)
    page.in_control(OPERATOR)
    page.clear_toasts()
    return page


def robot_awake(app) -> bool:
    return app.state.runtime.link.latest_state().awake


def shows_resting(page: OperatorPage) -> None:
    banner = page.wait_shown("resting-banner", 20.0)
    assert "resting" in banner.text and "stands up" in banner.text  # what waking will do, before it is pressed
    page.wait(lambda _: page.el("status").get_attribute("data-awake") == "false", 5.0, "the state line shows awake")
    assert "RESTING" in page.el("status").text
    assert not page.el("rest").is_displayed()


def test_the_resting_robot_is_shown_and_only_wake_up_stands_it_up_with_the_camera_live(app, operator: OperatorPage):
    page = operator
    if robot_awake(app):  # a virtual Pepper that starts awake: rest it through the page first
        page.click("rest")
        page.wait_toast("info", "motors off", WAKE_WITHIN_S)
    shows_resting(page)
    assert not robot_awake(app), "the page says resting, the robot is awake"

    # While it rests, nothing that would move it is offered, and a stale page's start is refused with the way out.
    page.wait_enabled("wake")
    for button in MOTION_BUTTONS:
        assert not page.el(button).is_enabled(), f"{button} is enabled while the robot rests"
    page.force_click("start-step")
    page.wait_toast("error", "wake it up first (it will stand up)")
    assert app.state.runtime.machine is None or app.state.runtime.machine.finished
    assert not robot_awake(app)

    page.click("wake")
    page.wait_toast("success", "awake and standing", WAKE_WITHIN_S)
    assert robot_awake(app)
    page.wait_hidden("resting-banner", 5.0)
    page.wait(lambda _: page.el("status").get_attribute("data-awake") == "true", 5.0, "the state line shows resting")
    assert "RESTING" not in page.el("status").text
    page.wait_shown("rest", 5.0)
    page.wait_enabled("start-step", 5.0)

    # The camera streams live: a decoded 320 px image, and a later capture after it.
    page.wait(
        lambda d: d.execute_script("return document.getElementById('camera').naturalWidth") == 320,
        15.0,
        "no 320 px wide camera image",
    )
    first = page.wait_text("camera-info", "320×240 px", 10.0)
    page.wait(lambda _: page.el("camera-info").text not in ("", first), 10.0, "the camera image is not live")
