"""The operator app served for real and driven by headless Chromium, for the browser tests.

- `served(settings)`: the app under uvicorn on a free loopback port in a background thread (the
  serve benchmark's `running_app`), with a watcher's HTTP client beside it to read what the API says;
- `chromium()`: Debian's headless Chromium through its chromedriver (never a downloaded browser),
  with SwiftShader for the 3D view's WebGL;
- `OperatorPage`: one browser on the control page, with explicit waits on its elements;
- `ViewPage`: one browser window on the 3D view, its buttons and notifications, and its panel in the viewer;
- `quiet_robot(runtime)`: between tests, no session running, no phase on the worker, no latched stop.
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import httpx

from backend.benchmarks.serve_bench import CHROMEDRIVER, CHROMIUM, TOKEN, running_app
from backend.config import Settings

# The suite runs on two workers (pytest-xdist): a browser then shares the cores with another test, and pages
# start and draw more slowly. Waits are for conditions, so a longer bound costs nothing when they come soon.
WAIT_SCALE = 3.0 if os.environ.get("PYTEST_XDIST_WORKER") else 1.0

HEADLESS_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    # WebGL in software, for the 3D view.
    "--use-gl=swiftshader",
    "--enable-unsafe-swiftshader",
    "--window-size=1280,1100",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-extensions",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # Pages that are not in front keep polling: the tests open a second window beside the control page.
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
)
STATUS_TIME = re.compile(r"robot time (-?[\d.]+) s")
# The 3D view's window: its scene is rendered in software, and every WebDriver call waits for the page, so
# a smaller canvas keeps the view answering on a busy machine (the panel still shows beside the scene).
VIEW_WINDOW_PX = (900, 700)


def chromium_available() -> bool:
    return CHROMIUM.exists() and CHROMEDRIVER.exists()


def browser_test_marks() -> list:
    """What every browser test module is marked with: slow, and skipped where Debian's Chromium is missing."""
    import pytest

    return [
        pytest.mark.slow,
        pytest.mark.skipif(not chromium_available(), reason="Debian's chromium and chromedriver are not installed"),
    ]


def browser_settings(**sections: Any) -> Settings:
    """The app's settings for the browser tests: the simulator 3x faster than the clock, no state bus, the
    live camera at 5 frames/s (Chromium, the simulator at 3x, the planner and the app share 2 cores here; the
    15 frames/s default is measured by `bench serve`), the grasp and perception defaults unless a section is
    given (a dict of changes per section)."""
    settings = Settings()
    changes: dict[str, Any] = {
        "sim": settings.sim.model_copy(update={"realtime_factor": 3.0}),
        "app": settings.app.model_copy(update={"bus_enabled": False, "camera_rate_hz": 5.0}),
    }
    for name, values in sections.items():
        changes[name] = getattr(settings, name).model_copy(update=values)
    return settings.model_copy(update=changes)


class Watcher:
    """A logged-in watcher speaking to the API with its bearer token (it never takes control)."""

    def __init__(self, base: str, name: str = "observer") -> None:
        reply = httpx.post(f"{base}/api/login", json={"token": TOKEN, "name": name}, timeout=10.0)
        reply.raise_for_status()
        headers = {"Authorization": f"Bearer {reply.json()['session_token']}"}
        self.client = httpx.Client(base_url=base, headers=headers, timeout=10.0)

    def get(self, path: str) -> Any:
        reply = self.client.get(path)
        reply.raise_for_status()
        return reply.json()

    def state(self) -> dict:
        return self.get("/api/state")

    def plan(self) -> dict:
        return self.get("/api/plan")

    def close(self) -> None:
        self.client.close()


@dataclass
class Served:
    base: str
    app: Any
    watcher: Watcher

    @property
    def runtime(self) -> Any:
        return self.app.state.runtime

    @property
    def desk(self) -> Any:
        return self.app.state.desk

    def extra(self, type_name: str) -> Any | None:
        return next((e for e in self.app.state.extras if type(e).__name__ == type_name), None)


@contextlib.contextmanager
def served(settings: Settings) -> Iterator[Served]:
    with running_app(settings) as (base, app):
        watcher = Watcher(base)
        try:
            yield Served(base, app, watcher)
        finally:
            watcher.close()


@contextlib.contextmanager
def chromium() -> Iterator[Any]:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for argument in HEADLESS_ARGS:
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        driver.set_page_load_timeout(30)
        driver.set_script_timeout(30)
        yield driver
    finally:
        driver.quit()


def wait_until(condition: Callable[[], Any], timeout_s: float, period_s: float = 0.02, message: str = "") -> Any:
    """Poll `condition` (a Python call: the API, the app in this process) until it is truthy."""
    deadline = time.monotonic() + WAIT_SCALE * timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(message or f"not within {timeout_s} s")
        time.sleep(period_s)


def quiet_robot(runtime: Any, timeout_s: float = 30.0) -> None:
    """No session running, no phase on the worker, no latched stop: what every test starts from."""
    machine = runtime.machine
    if machine is not None and not machine.finished:
        runtime.safety.estop()
    worker = runtime.sessions.worker
    if worker is not None:
        worker.join(timeout=timeout_s)
        assert not worker.is_alive(), "the session worker did not end"
    if runtime.link.latest_state().stopped:
        runtime.safety.release_stop()
    runtime.adapter.move_toward(0.0, 0.0, 0.0)


class OperatorPage:
    """One browser on the app's control page."""

    def __init__(self, driver: Any, base: str) -> None:
        self.driver = driver
        self.base = base

    # -- finding and waiting -------------------------------------------------------------------

    def el(self, element_id: str) -> Any:
        from selenium.webdriver.common.by import By

        return self.driver.find_element(By.ID, element_id)

    def wait(self, condition: Callable[[Any], Any], timeout_s: float = 10.0, message: str = "") -> Any:
        from selenium.common.exceptions import StaleElementReferenceException
        from selenium.webdriver.support.ui import WebDriverWait

        return WebDriverWait(
            self.driver,
            WAIT_SCALE * timeout_s,
            poll_frequency=0.05,
            ignored_exceptions=(StaleElementReferenceException,),
        ).until(condition, message)

    def wait_shown(self, element_id: str, timeout_s: float = 10.0) -> Any:
        return self.wait(lambda _: self.el(element_id).is_displayed() and self.el(element_id), timeout_s, element_id)

    def wait_hidden(self, element_id: str, timeout_s: float = 10.0) -> None:
        self.wait(lambda _: not self.el(element_id).is_displayed(), timeout_s, f"{element_id} still shown")

    def wait_enabled(self, element_id: str, timeout_s: float = 10.0) -> Any:
        return self.wait(lambda _: self.el(element_id).is_enabled() and self.el(element_id), timeout_s, element_id)

    def wait_text(self, element_id: str, text: str, timeout_s: float = 10.0) -> str:
        def has(_: Any) -> str | bool:
            shown = self.el(element_id).text
            return shown if text in shown else False

        return self.wait(has, timeout_s, f"{element_id} never said {text!r}")

    def phase_state(self, phase: str) -> str:
        return self.el(f"phase-{phase}").get_attribute("data-state") or ""

    def wait_phase(self, phase: str, states: tuple[str, ...], timeout_s: float) -> str:
        return self.wait(
            lambda _: self.phase_state(phase) in states and self.phase_state(phase),
            timeout_s,
            f"the phase list never marked {phase} {' or '.join(states)}",
        )

    def toasts(self, kind: str | None = None) -> list[str]:
        selector = f"#toasts .toast{'.' + kind if kind else ''}"
        return self.driver.execute_script(
            "return Array.from(document.querySelectorAll(arguments[0])).map((t) => t.textContent)", selector
        )

    def wait_toast(self, kind: str, text: str, timeout_s: float = 10.0) -> str:
        from selenium.common.exceptions import TimeoutException

        def found(_: Any) -> str | bool:
            return next((t for t in self.toasts(kind) if text in t), False)

        try:
            return self.wait(found, timeout_s)
        except TimeoutException:
            raise AssertionError(f"no {kind} toast saying {text!r}; the page showed {self.toasts()}") from None

    def clear_toasts(self) -> None:
        self.driver.execute_script("document.getElementById('toasts').replaceChildren()")

    def robot_time_s(self) -> float | None:
        match = STATUS_TIME.search(self.el("status").text)
        return float(match.group(1)) if match else None

    # -- doing -----------------------------------------------------------------------------------

    def open(self) -> None:
        self.driver.get(self.base + "/")
        self.wait(
            lambda _: self.el("login").is_displayed() or self.el("panel").is_displayed(), 20.0, "the page did not start"
        )

    def log_in(self, name: str, token: str = TOKEN) -> None:
        field = self.wait_shown("login-token")
        field.clear()
        field.send_keys(token)
        self.el("login-name").clear()
        self.el("login-name").send_keys(name)
        self.el("login-button").click()

    def log_out(self) -> None:
        """End this browser's login, if it has one (names are unique among live logins), and forget it."""
        if self.driver.current_url.startswith(self.base):
            self.fetch("POST", "/api/logout")
        self.driver.delete_all_cookies()

    def logged_in_as(self, name: str) -> None:
        """On the control page, logged in as `name` (logging in again if the page shows the form)."""
        if not self.driver.current_url.startswith(self.base):
            self.open()
        if not self.el("panel").is_displayed() or f"{name} ·" not in self.el("whoami").text:
            self.log_out()
            self.open()
            self.log_in(name)
        self.wait_shown("panel", 20.0)
        self.wait_text("whoami", name)

    def in_control(self, name: str) -> None:
        """Logged in as `name` and holding control (taken over from anyone else, answering the confirm)."""
        from selenium.common.exceptions import TimeoutException, WebDriverException

        self.logged_in_as(name)
        mine = f"You ({name}) control the robot"

        def attempt(_: Any) -> bool:
            # The page learns of control changes at its next poll: a button it shows may be gone a moment later.
            text = self.el("control-status").text
            if mine in text or "…" in text:
                return mine in text
            try:
                if self.el("take-control").is_displayed():
                    self.press(self.el("take-control"))
                elif self.el("take-over").is_displayed():
                    self.press(self.el("take-over"))
                    self.accept_confirm()
                self.wait_text("control-status", mine, 3.0)
            except (TimeoutException, WebDriverException):
                return False
            return True

        self.wait(attempt, 20.0, f"{name} could not take control")

    def accept_confirm(self) -> str:
        from selenium.webdriver.support import expected_conditions as ec

        alert = self.wait(ec.alert_is_present(), 5.0, "no confirm() came")
        text = alert.text
        alert.accept()
        return text

    def centre(self, element: Any) -> Any:
        """Scroll an element to the middle of the window: the page's sticky top bar covers the top edge."""
        self.driver.execute_script("arguments[0].scrollIntoView({block: 'center', inline: 'nearest'})", element)
        return element

    def press(self, element: Any) -> None:
        self.centre(element).click()

    def click(self, element_id: str) -> None:
        self.press(self.wait_enabled(element_id))

    def force_click(self, element_id: str) -> None:
        """Click a button even while the page has it disabled: what a stale page would send."""
        self.driver.execute_script(
            "const b = document.getElementById(arguments[0]); b.disabled = false; b.click();", element_id
        )

    def fetch(self, method: str, path: str, body: Any = None) -> dict:
        """A request from the page itself (its login cookie): {status, body}."""
        return self.driver.execute_async_script(
            """
            const [method, path, body, done] = arguments;
            const init = {method, credentials: "same-origin", headers: {"Content-Type": "application/json"}};
            if (body !== null) init.body = JSON.stringify(body);
            fetch(path, init)
              .then(async (r) => done({status: r.status, body: await r.json().catch(() => null)}))
              .catch((e) => done({status: 0, body: String(e)}));
            """,
            method,
            path,
            body,
        )


class ViewPage:
    """One browser window on the 3D view (`/view/`, viser's page), and the viewer's panel for it."""

    def __init__(self, driver: Any, base: str, viewer: Any) -> None:
        self.driver = driver
        self.base = base
        self.viewer = viewer
        self.client_id: int | None = None
        self.panel: Any = None

    def open(self, timeout_s: float = 30.0) -> None:
        """Load the view and wait until viser knows this browser and its panel is built."""
        from selenium.webdriver.common.by import By

        before = set(self.viewer.server.get_clients())
        self.driver.set_window_size(*VIEW_WINDOW_PX)
        self.driver.get(self.base + "/view/")
        wait_until(lambda: self.driver.find_elements(By.TAG_NAME, "canvas"), timeout_s, message="no 3D canvas")
        new = wait_until(
            lambda: set(self.viewer.server.get_clients()) - before, timeout_s, message="the view did not connect"
        )
        assert len(new) == 1, f"more than one new viewer client: {new}"
        (self.client_id,) = new
        self.panel = wait_until(lambda: self.viewer.panel(self.client_id), 10.0, message="no panel for the view")
        # Each view's scene is its own, built by the viewer's worker once the browser has connected.
        wait_until(lambda: self.viewer.scene_of(self.client_id), timeout_s, message="no scene for the view")

    def connected(self) -> bool:
        return self.client_id in self.viewer.server.get_clients()

    def press(self, label: str, timeout_s: float = 10.0) -> None:
        """Click an enabled button of the panel, as the operator does (found and clicked in one script: the
        software-rendered 3D scene keeps the browser busy, and every WebDriver call waits for it)."""
        script = """
            const button = Array.from(document.querySelectorAll("button"))
              .find((b) => b.textContent.trim() === arguments[0] && !b.disabled);
            if (!button) return false;
            button.scrollIntoView({block: "center"});
            button.click();
            return true;
        """
        wait_until(
            lambda: self.driver.execute_script(script, label),
            timeout_s,
            0.1,
            f"no enabled {label!r} button in the 3D view's panel",
        )

    def notifications(self) -> list[str]:
        return self.driver.execute_script(
            "return Array.from(document.querySelectorAll('.mantine-Notification-root')).map((n) => n.textContent)"
        )

    def wait_notification(self, text: str, timeout_s: float = 10.0) -> str:
        return wait_until(
            lambda: next((n for n in self.notifications() if text in n), None),
            timeout_s,
            0.05,
            f"the 3D view never notified {text!r}",
        )
