"""The operator API over a live simulated Pepper: login, one controller at a time, waking and rest, bad requests,
and a fuzz."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("fastapi")

from fastapi.testclient import TestClient  # noqa: E402

from backend.app.calibration_status import camera_calibration_status  # noqa: E402
from backend.app.logins.control import SESSION_COOKIE  # noqa: E402
from backend.config import Settings  # noqa: E402
from backend.geometry.camera import PinholeCamera  # noqa: E402
from backend.geometry.camera_file import CameraCalibration, save_camera_calibration  # noqa: E402
from backend.served_app import create_app  # noqa: E402
from backend.sessions.store import SessionStore  # noqa: E402
from tests.support.served import LOOPBACK_URL  # noqa: E402

TOKEN = "test-token"
FOREIGN_ORIGIN = "http://127.0.0.1:9999"  # another port of this machine: the same site, another origin
POWER = ("/api/robot/wake", "/api/robot/rest")
RESTING = "the robot is resting (motors off): wake it up first (it will stand up)"
STAND_INIT_HIP_PITCH_RAD = -0.03
REST_HIP_PITCH_RAD = -1.0


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    settings = Settings()
    # The simulator runs against the clock, three times faster, so that fuzzed motions end quickly.
    settings = settings.model_copy(
        update={
            "sim": settings.sim.model_copy(update={"realtime_factor": 3.0}),
            "app": settings.app.model_copy(update={"bus_enabled": False, "viewer_enabled": False}),
        }
    )
    store = SessionStore(tmp_path_factory.mktemp("sessions"))
    application = create_app(settings, token=TOKEN, store=store)
    with TestClient(application, base_url=LOOPBACK_URL) as client:
        application.state.test_client = client
        yield application


def login(app, name: str) -> dict[str, str]:
    client: TestClient = app.state.test_client
    reply = client.post("/api/login", json={"token": TOKEN, "name": name})
    assert reply.status_code == 200, reply.text
    client.cookies.clear()  # each test operator speaks with its bearer token only
    headers = {"Authorization": f"Bearer {reply.json()['session_token']}"}
    app.state.logins.append(headers)
    return headers


@pytest.fixture
def client(app) -> TestClient:
    client = app.state.test_client
    client.cookies.clear()
    app.state.logins = []
    yield client
    for headers in app.state.logins:  # names are unique among live logins: each test's operators leave
        client.post("/api/logout", headers=headers)


@pytest.fixture
def alice(app, client):
    headers = login(app, "alice")
    assert client.post("/api/control", json={"takeover": True}, headers=headers).status_code == 200
    yield headers
    client.delete("/api/control", headers=headers)


def test_nothing_is_served_to_someone_not_logged_in(client):
    assert client.post("/api/login", json={"token": "wrong", "name": "mallory"}).status_code == 401
    for path in ("/api/state", "/api/plan", "/api/camera", "/api/cameras", "/api/config", "/api/sessions", "/api/map"):
        reply = client.get(path)
        assert reply.status_code == 401, path
        assert "log in" in reply.json()["detail"]
    assert client.post("/api/estop").status_code == 401
    assert client.get("/api/health").status_code == 200  # only liveness is public


def test_a_watcher_sees_whether_the_cameras_are_calibrated(app, client):
    watcher = login(app, "watcher")
    status = client.get("/api/cameras", headers=watcher).json()
    assert status["camera_file"] is None
    assert status["cameras"] == {"top": {"calibrated": False}, "bottom": {"calibrated": False}}


def test_a_camera_file_shows_each_calibration_and_its_age(tmp_path):
    file = tmp_path / "cameras.json"
    when = time.time() - 3 * 86400
    camera = PinholeCamera(640, 480, 560.0, 556.0, 327.0, 231.0, (-0.1, 0.03, 0.0, 0.0, 0.0))
    save_camera_calibration(file, "sim", "top", CameraCalibration(camera, 0.12, 28, when))
    status = camera_calibration_status(str(file))
    top = status["cameras"]["top"]
    assert top["calibrated"] and top["fx_px"] == 560.0 and top["rms_px"] == 0.12 and top["views"] == 28
    assert top["age_s"] == pytest.approx(3 * 86400, abs=60)
    assert status["cameras"]["bottom"] == {"calibrated": False}
    file.write_text("{broken")
    assert "not a readable camera file" in camera_calibration_status(str(file))["error"]


def test_a_watcher_sees_the_robot_and_a_camera_image(app, client):
    watcher = login(app, "watcher")
    state = client.get("/api/state", headers=watcher).json()
    assert state["connected"] and "HeadYaw" in state["joints_rad"]
    deadline = time.monotonic() + 10
    while client.get("/api/camera", headers=watcher).status_code != 200 and time.monotonic() < deadline:
        time.sleep(0.1)
    info = client.get("/api/camera", headers=watcher).json()
    assert info["camera"] in ("top", "bottom") and info["width_px"] == 320
    jpeg = client.get("/api/camera/latest.jpg", headers=watcher)
    assert jpeg.headers["content-type"] == "image/jpeg" and jpeg.content[:2] == b"\xff\xd8"


def test_only_the_controller_commands_and_a_takeover_is_explicit_and_logged(app, client, alice):
    bob = login(app, "bob")
    refused = client.post("/api/teleop/hand", json={"side": "right", "action": "open"}, headers=bob)
    assert refused.status_code == 403 and "alice controls" in refused.json()["detail"]
    assert client.post("/api/control", json={}, headers=bob).status_code == 403
    status = client.get("/api/control", headers=bob).json()
    assert status == {"controller": "alice", "you": "bob", "you_control": False}
    taken = client.post("/api/control", json={"takeover": True}, headers=bob)
    assert taken.status_code == 200
    assert app.state.desk.log[-1]["action"] == "taken over" and app.state.desk.log[-1]["previous"] == "alice"
    assert client.post("/api/teleop/hand", json={"side": "right", "action": "open"}, headers=alice).status_code == 403
    client.delete("/api/control", headers=bob)


def test_anyone_logged_in_may_press_the_estop(app, client, alice):
    watcher = login(app, "watcher")
    reply = client.post("/api/estop", headers=watcher)
    assert reply.status_code == 200 and reply.json()["stopped"]
    assert client.get("/api/state", headers=watcher).json()["stopped"]
    # Stopped means stopped: motion is refused until the controller releases it.
    assert client.post("/api/teleop/jog", json={"vx_mps": 0.1}, headers=alice).status_code == 503
    assert client.post("/api/estop/release", headers=alice).status_code == 200
    assert not client.get("/api/state", headers=watcher).json()["stopped"]


def test_a_jog_lapses_unless_renewed(client, alice):
    reply = client.post("/api/teleop/jog", json={"vx_mps": 0.2}, headers=alice)
    assert reply.status_code == 200 and reply.json()["expires_in_s"] == pytest.approx(0.5)
    time.sleep(0.2)
    assert client.get("/api/state", headers=alice).json()["base_moving"]
    time.sleep(1.5)  # nobody renewed it
    assert not client.get("/api/state", headers=alice).json()["base_moving"]


# -- waking and rest: the robot stands up only when the operator in control asks ---------------------------


def awake(client: TestClient, headers: dict[str, str]) -> bool:
    return client.get("/api/state", headers=headers).json()["awake"]


@pytest.fixture
def resting(client, alice):
    """Alice's robot put to rest through the API; woken again after the test, whatever it left behind."""
    reply = client.post("/api/robot/rest", headers=alice)
    assert reply.status_code == 200, reply.text
    yield alice
    if client.get("/api/plan", headers=alice).json()["status"] == "running":
        client.post("/api/session/stop", headers=alice)
    if client.get("/api/state", headers=alice).json()["stopped"]:
        client.post("/api/estop/release", headers=alice)
    woken = client.post("/api/robot/wake", headers=alice)
    assert woken.status_code == 200 and woken.json()["awake"], woken.text


def test_waking_and_rest_need_a_login(client):
    for path in POWER:
        reply = client.post(path)
        assert reply.status_code == 401 and "log in" in reply.json()["detail"], path


def test_waking_and_rest_need_the_control(app, client, alice):
    bob = login(app, "bob")
    for path in POWER:
        reply = client.post(path, headers=bob)
        assert reply.status_code == 403 and "alice controls" in reply.json()["detail"], path
    assert awake(client, alice)


@pytest.mark.parametrize("path", POWER)
@pytest.mark.parametrize("browser_headers", [{"Origin": FOREIGN_ORIGIN}, {"Sec-Fetch-Site": "cross-site"}])
def test_waking_and_rest_from_another_origin_are_refused_even_with_the_login_cookie(
    client, alice, path, browser_headers
):
    client.cookies.set(SESSION_COOKIE, alice["Authorization"].removeprefix("Bearer "))
    try:
        reply = client.post(path, headers=browser_headers)
    finally:
        client.cookies.clear()
    assert reply.status_code == 403, reply.text
    assert awake(client, alice)


def test_rest_turns_the_motors_off_and_wake_up_stands_the_robot_up(client, alice):
    rested = client.post("/api/robot/rest", headers=alice)
    assert rested.status_code == 200 and rested.json()["awake"] is False
    state = client.get("/api/state", headers=alice).json()
    assert state["awake"] is False
    assert state["joints_rad"]["HipPitch"] == pytest.approx(REST_HIP_PITCH_RAD, abs=0.15)  # bent forward

    woken = client.post("/api/robot/wake", headers=alice)
    assert woken.status_code == 200 and woken.json()["awake"] is True
    state = client.get("/api/state", headers=alice).json()
    assert state["awake"] is True
    assert state["joints_rad"]["HipPitch"] == pytest.approx(STAND_INIT_HIP_PITCH_RAD, abs=0.1)  # standing


def test_starting_a_session_while_the_robot_rests_is_409_with_the_way_out(client, resting):
    before = client.get("/api/plan", headers=resting).json()
    reply = client.post("/api/sessions", json={"mode": "step"}, headers=resting)
    assert reply.status_code == 409 and reply.json()["detail"] == RESTING
    assert client.get("/api/plan", headers=resting).json()["session_id"] == before["session_id"]  # none started


def test_phases_and_teleop_while_the_robot_rests_are_409_with_the_way_out(client, alice):
    assert client.post("/api/sessions", json={"mode": "step"}, headers=alice).status_code == 200
    assert client.post("/api/robot/rest", headers=alice).status_code == 200
    try:
        for path, body in (
            ("/api/phases/run", {}),
            ("/api/teleop/jog", {"vx_mps": 0.1}),
            ("/api/teleop/head", {"yaw_rad": 0.2, "pitch_rad": 0.0}),
            ("/api/teleop/hand", {"side": "right", "action": "open"}),
        ):
            reply = client.post(path, json=body, headers=alice)
            assert reply.status_code == 409 and reply.json()["detail"] == RESTING, (path, reply.text)
        assert client.get("/api/plan", headers=alice).json()["running_phase"] is None
    finally:
        assert client.post("/api/session/stop", headers=alice).status_code == 200
        assert client.post("/api/estop/release", headers=alice).status_code == 200
        assert client.post("/api/robot/wake", headers=alice).status_code == 200


def test_waking_or_resting_while_the_estop_is_pressed_is_409_and_changes_nothing(client, resting):
    assert client.post("/api/estop", headers=resting).status_code == 200
    reply = client.post("/api/robot/wake", headers=resting)
    assert reply.status_code == 409 and "release the stop" in reply.json()["detail"]
    assert not awake(client, resting)
    assert client.post("/api/estop/release", headers=resting).status_code == 200
    assert client.post("/api/robot/wake", headers=resting).status_code == 200
    assert client.post("/api/estop", headers=resting).status_code == 200
    reply = client.post("/api/robot/rest", headers=resting)
    assert reply.status_code == 409 and "release the stop" in reply.json()["detail"]
    assert awake(client, resting)


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/api/teleop/jog", b'{"vx_mps": NaN}'),
        ("/api/teleop/jog", b'{"vx_mps": 3.0}'),
        ("/api/teleop/jog", b"not json"),
        ("/api/teleop/head", b'{"yaw_rad": 5.0, "pitch_rad": 0.0}'),
        ("/api/teleop/arm", b'{"names": ["RElbowRoll"], "angles_rad": [0.1, 0.2]}'),
        ("/api/teleop/hand", b'{"side": "middle", "action": "open"}'),
        ("/api/phases/run", b'{"phase": "dance"}'),
        ("/api/target/pixel", b'{"camera": "top", "u_px": -4, "v_px": 10}'),
        ("/api/target/point", b'{"point_base_m": [1.0, "x", 0.8]}'),
        ("/api/target/mapped", b'{"object_id": 0}'),
        ("/api/target/mapped", b'{"object_id": "bottle"}'),
        ("/api/sessions", b'{"mode": "sometimes"}'),
    ],
)
def test_malformed_and_out_of_range_commands_get_422_and_change_nothing(client, alice, path, body):
    before = client.get("/api/state", headers=alice).json()
    reply = client.post(path, content=body, headers={**alice, "content-type": "application/json"})
    assert reply.status_code == 422, reply.text
    assert reply.json()["detail"]
    after = client.get("/api/state", headers=alice).json()
    assert after["joints_rad"] == pytest.approx(before["joints_rad"], abs=1e-3)
    assert after["base_odometry"] == pytest.approx(before["base_odometry"], abs=1e-3)


def test_unknown_joints_and_phases_out_of_turn_are_refused_with_the_reason(client, alice):
    reply = client.post("/api/teleop/arm", json={"names": ["Tail"], "angles_rad": [0.0]}, headers=alice)
    assert reply.status_code == 409 and "Tail" in reply.json()["detail"]
    plan = client.get("/api/plan", headers=alice).json()
    if plan["status"] in (None, "succeeded", "failed", "stopped"):
        reply = client.post("/api/phases/run", json={}, headers=alice)
        assert reply.status_code == 409 and "session" in reply.json()["detail"]


def test_an_operator_target_behind_the_robot_is_rejected_with_the_reason(client, alice):
    started = client.post("/api/sessions", json={"mode": "step"}, headers=alice)
    assert started.status_code == 200, started.text
    reply = client.post("/api/target/point", json={"point_base_m": [-0.5, 0.0, 0.8]}, headers=alice)
    assert reply.status_code == 422 and "behind" in reply.json()["detail"]
    reply = client.post("/api/target/pixel", json={"camera": "top", "u_px": 4000, "v_px": 10}, headers=alice)
    assert reply.status_code == 422 and "outside" in reply.json()["detail"]
    assert client.post("/api/session/stop", headers=alice).status_code == 200
    assert client.post("/api/estop/release", headers=alice).status_code == 200


def test_the_map_is_empty_before_a_session_and_an_unknown_mapped_object_is_no_target(client, alice):
    reply = client.get("/api/map", headers=alice)
    assert reply.status_code == 200
    if client.get("/api/plan", headers=alice).json()["session_id"] is None:
        assert reply.json()["objects"] == []
    assert client.post("/api/sessions", json={"mode": "step"}, headers=alice).status_code == 200
    reply = client.post("/api/target/mapped", json={"object_id": 7}, headers=alice)
    assert reply.status_code == 422 and "no mapped object 7" in reply.json()["detail"]
    assert client.get("/api/plan", headers=alice).json()["target_base_m"] is None
    assert client.post("/api/session/stop", headers=alice).status_code == 200
    assert client.post("/api/estop/release", headers=alice).status_code == 200


def test_a_running_session_keeps_the_live_camera_at_the_recording_rate(app, client, alice):
    rate_hz = app.state.runtime.settings.app.record_frames_hz
    started = client.post("/api/sessions", json={"mode": "step"}, headers=alice)
    assert started.status_code == 200, started.text
    session_id = started.json()["id"]
    try:
        time.sleep(2.5)  # robot time runs three times faster here: several recording periods
        events = client.get(f"/api/sessions/{session_id}/events", params={"kind": "frame"}, headers=alice).json()
        live = [e for e in events if e["data"].get("live")]
        assert len(live) >= 2, events
        times = [e["robot_time_s"] for e in live]
        assert min(b - a for a, b in zip(times, times[1:], strict=False)) >= 1.0 / rate_hz - 1e-6
        name = live[0]["data"]["path"].split("/")[-1]
        first = client.get(f"/api/sessions/{session_id}/frames/{name}", headers=alice)
        assert first.status_code == 200 and first.content[:2] == b"\xff\xd8"
    finally:
        assert client.post("/api/session/stop", headers=alice).status_code == 200
        assert client.post("/api/estop/release", headers=alice).status_code == 200


def test_the_classes_a_session_may_fetch_are_the_detectors_and_need_a_login(client, alice):
    assert client.get("/api/targets").status_code == 401
    classes = client.get("/api/targets", headers=alice).json()
    assert classes["detector"] == "ssd-oidv4" and classes["default"] == "bottle"
    assert {"Bottle", "Box", "Mug", "Coffee cup", "Book", "Computer mouse"} <= set(classes["labels"])
    assert "???" not in classes["labels"]  # the label map's background is no class


def test_a_session_fetches_the_class_it_is_started_for_spelt_as_the_detector_does(client, alice):
    started = client.post("/api/sessions", json={"mode": "step", "target_label": "coffee CUP"}, headers=alice)
    assert started.status_code == 200, started.text
    assert started.json()["target"] == {"label": "Coffee cup", "text": None}
    assert client.get("/api/plan", headers=alice).json()["target"] == {"label": "Coffee cup", "text": None}
    stored = client.get(f"/api/sessions/{started.json()['id']}", headers=alice).json()["session"]
    assert stored["target"] == {"label": "Coffee cup", "text": None}
    assert client.post("/api/session/stop", headers=alice).status_code == 200
    assert client.post("/api/estop/release", headers=alice).status_code == 200
    started = client.post("/api/sessions", json={"mode": "step"}, headers=alice)  # none named: the configured one
    assert started.json()["target"] == {"label": "Bottle", "text": None}
    assert client.post("/api/session/stop", headers=alice).status_code == 200
    assert client.post("/api/estop/release", headers=alice).status_code == 200


def test_a_session_fetches_the_box_that_says_a_name_and_records_both(client, alice):
    body = {"mode": "step", "target_label": "box", "target_text": " Ibuprofen 400 "}
    started = client.post("/api/sessions", json=body, headers=alice)
    assert started.status_code == 200, started.text
    assert started.json()["target"] == {"label": "Box", "text": "Ibuprofen 400"}
    stored = client.get(f"/api/sessions/{started.json()['id']}", headers=alice).json()["session"]
    assert stored["target"] == {"label": "Box", "text": "Ibuprofen 400"}
    assert client.get("/api/plan", headers=alice).json()["target"]["text"] == "Ibuprofen 400"
    assert client.post("/api/session/stop", headers=alice).status_code == 200
    assert client.post("/api/estop/release", headers=alice).status_code == 200


@pytest.mark.parametrize("text", ["", "!!! ...", "x" * 201, "Ibu\x00profen", "Ibuprofen\n"])
def test_a_session_for_a_text_no_print_could_carry_is_refused_and_nothing_starts(client, alice, text):
    before = client.get("/api/plan", headers=alice).json()["session_id"]
    reply = client.post("/api/sessions", json={"mode": "step", "target_text": text}, headers=alice)
    assert reply.status_code == 422
    if text == "!!! ...":
        assert "needs a letter or a digit" in reply.json()["detail"]
    assert client.get("/api/plan", headers=alice).json()["session_id"] == before


@pytest.mark.parametrize("label", ["spoon", "", "x" * 101, "Bottle\n", "<img src=x onerror=alert(1)>"])
def test_a_session_for_a_class_the_detector_lacks_is_refused_naming_the_classes_and_nothing_starts(
    client, alice, label
):
    before = client.get("/api/plan", headers=alice).json()["session_id"]
    reply = client.post("/api/sessions", json={"mode": "step", "target_label": label}, headers=alice)
    assert reply.status_code == 422
    if label == "spoon":
        assert "no class 'spoon'" in reply.json()["detail"] and "Bottle" in reply.json()["detail"]
    assert client.get("/api/plan", headers=alice).json()["session_id"] == before


def test_the_config_is_readable_without_the_token_and_updates_are_validated(client, alice):
    config = client.get("/api/config", headers=alice).json()
    assert config["app"]["token"] == "********" and TOKEN not in str(config)
    assert config["app"]["bus_router_password"] == "********"
    bad = client.patch("/api/config", json={"section": "grasp", "values": {"max_error_m": -1.0}}, headers=alice)
    assert bad.status_code == 422
    assert client.get("/api/config", headers=alice).json()["grasp"]["max_error_m"] == config["grasp"]["max_error_m"]
    good = client.patch("/api/config", json={"section": "grasp", "values": {"max_error_m": 0.025}}, headers=alice)
    assert good.status_code == 200 and good.json()["grasp"]["max_error_m"] == 0.025
    assert (
        client.patch("/api/config", json={"section": "app", "values": {"token": "x"}}, headers=alice).status_code == 422
    )


def test_the_openapi_schema_is_served(client):
    schema = client.get("/openapi.json").json()
    assert {"/api/login", "/api/state", "/api/estop", "/api/teleop/jog", "/api/sessions"} <= set(schema["paths"])


def test_every_number_of_every_section_the_api_edits_refuses_non_finite_and_absurd_values(app, alice, client):
    """What the fuzz below cannot send (JSON has no NaN), sent by hand: every numeric field, four ways."""
    before = app.state.runtime.settings
    tried = 0
    for section in ("grasp", "perception", "app"):
        for name, info in type(getattr(before, section)).model_fields.items():
            if info.annotation not in (int, float):
                continue
            for raw in ("NaN", "Infinity", "-Infinity", "1e308"):
                body = f'{{"section": "{section}", "values": {{"{name}": {raw}}}}}'
                reply = client.patch("/api/config", content=body, headers={**alice, "Content-Type": "application/json"})
                assert reply.status_code == 422, (section, name, raw, reply.text)
                tried += 1
    assert tried > 100
    assert app.state.runtime.settings == before


@pytest.mark.slow
def test_a_schema_driven_fuzz_finds_no_server_error(app, alice):
    schemathesis = pytest.importorskip("schemathesis")
    from hypothesis import HealthCheck, given, settings

    client: TestClient = app.state.test_client
    # From the served document, not from the app: loading it through the app would run its lifespan again.
    schema = schemathesis.openapi.from_dict(client.get("/openapi.json").json())
    failures: list[str] = []
    calls: list[int] = []
    for operation in schema.get_all_operations():
        op = operation.ok()

        @settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck), database=None)
        @given(case=op.as_strategy())
        def check(case):
            # A stop is fine, but it would stall the rest; a logout would end the fuzzing operator's login.
            if case.path in ("/api/estop", "/api/session/stop", "/api/logout"):
                return

            def given_or_none(value):
                return None if type(value).__name__ == "NotSet" else value

            body = given_or_none(case.body)
            response = client.request(
                case.method,
                case.formatted_path,
                headers={
                    **{k: v for k, v in (given_or_none(case.headers) or {}).items() if k.lower() != "authorization"},
                    **alice,
                },
                params=given_or_none(case.query),
                json=body if not isinstance(body, bytes) else None,
            )
            calls.append(response.status_code)
            if response.status_code >= 500:
                failures.append(f"{case.method} {case.formatted_path} {case.body!r}: {response.status_code}")

        check()
    client.post("/api/estop/release", headers=alice)
    assert not failures, "\n".join(failures[:20])
    import collections

    assert len(calls) > 100 and sum(code == 200 for code in calls) > 20, collections.Counter(calls)
