"""The replay page in headless Chromium: a stored session's key frames with the world map its phases left."""

from __future__ import annotations

import json

import pytest

from backend.benchmarks.sim_runs import run_sim_session
from backend.served_app import create_app
from backend.sessions.store import SessionStore
from tests.support.browser import OperatorPage, browser_settings, browser_test_marks, chromium
from tests.support.grasp_sim import DATASHEET_SCENARIO, ORACLE
from tests.support.served import serve_app

pytestmark = browser_test_marks()
TOKEN = "replay-secret"


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """One oracle session, stored; the app serving that store."""
    store = SessionStore(tmp_path_factory.mktemp("sessions"))
    result = run_sim_session(DATASHEET_SCENARIO, 0, ORACLE, store)
    assert result.success, result
    with serve_app(create_app(browser_settings(), token=TOKEN, store=store)) as base:
        yield base, result.session_id
    store.close()


def test_the_replay_draws_the_map_of_the_shown_frame_and_follows_the_frames(stored):
    base, session_id = stored
    with chromium() as driver:
        page = OperatorPage(driver, base)
        page.open()
        page.log_in("reviewer", token=TOKEN)
        page.wait_shown("panel")
        driver.get(f"{base}/session.html?id={session_id}")
        page.wait(lambda _: "target #" in page.el("replay-map-info").text, 10.0, "the replay shows no map")
        assert page.el("replay-map-info").text.startswith("after search")  # the first frame: the search's map
        drawn = json.loads(page.el("replay-map").get_attribute("data-objects"))
        assert drawn and all(0 <= o["u"] <= 320 and 0 <= o["v"] <= 240 for o in drawn)  # the target at the centre
        page.el("replay-slider").send_keys("\ue010")  # End: the last frame
        page.wait(lambda _: "after search" not in page.el("replay-map-info").text, 5.0, "the map did not follow")
