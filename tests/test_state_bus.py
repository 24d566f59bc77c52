"""The state bus on real zenoh sessions over loopback, over the app's runtime on the simulated Pepper.

The app runs for real (uvicorn on a free loopback port); the bus's clients join it as an operator would,
with the credentials and zenoh configuration of GET /api/bus, which are the login's own. Peers without them,
or with a wrong password, hear nothing and get no answer; a watcher cannot put anything that reaches anyone
else; a login's credentials stop working when it ends.
"""

from __future__ import annotations

import dataclasses
import json
import stat
import threading
import time
from collections import Counter

import httpx
import pytest
import zenoh
from fastapi.testclient import TestClient
from pydantic import ValidationError  # noqa: E402

from backend.app.bus.state_bus import StateBus, start_bus
from backend.app.commands import BUS_COMMANDS, COMMANDS, Access, commands_module
from backend.app.live.feed import Topic
from backend.app.live.runtime import AppRuntime
from backend.app.logins.control import ControlDesk
from backend.app.schemas import BusAccess, CameraFrameInfo, DepthEstimateInfo, RobotStateMessage
from backend.config import Settings
from backend.errors import BusConfigError
from backend.fleet.remote_api import OWN_ROUTES, POST_COMMANDS
from backend.mapping.world_map import MapSnapshot
from backend.planner.records import BoxRecord, EstimateRecord, LookRecord, SessionEvent
from backend.served_app import create_app
from backend.transport.zenoh_setup import (
    check_endpoints,
    new_watcher_credentials,
    on_loopback,
    router_face_config,
    watcher_config,
)
from backend.util.images import JPEG_MAGIC, decode_image
from robot_adapters.virtual_naoqi.tls_terminator import self_signed_certificate
from tests.support.served import LOOPBACK_URL, serve_app, wait_for

TOKEN = "secret"


def with_app(settings: Settings, **values) -> Settings:
    return settings.model_copy(update={"app": settings.app.model_copy(update=values)})


def app_settings() -> Settings:
    """The app with its bus and without the 3D view (not under test here, and the host has 2 cores)."""
    return with_app(Settings(), viewer_enabled=False)


def login(base: str, name: str) -> str:
    reply = httpx.post(f"{base}/api/login", json={"token": TOKEN, "name": name}, timeout=10.0)
    reply.raise_for_status()
    return reply.json()["session_token"]


def bus_access(base: str, session_token: str) -> BusAccess:
    reply = httpx.get(f"{base}/api/bus", headers={"Authorization": f"Bearer {session_token}"}, timeout=10.0)
    reply.raise_for_status()
    return BusAccess.model_validate(reply.json())


def client_session(access: BusAccess) -> zenoh.Session:
    """An operator's tool: zenoh opened with the configuration GET /api/bus handed out, as it is."""
    return zenoh.open(zenoh.Config.from_json5(json.dumps(access.zenoh_config)))


def stranger_session(locators: list[str], user: str | None = None, password: str | None = None) -> zenoh.Session:
    """A peer that joins the bus's locators with the given credentials, or none. A peer opens even when no
    link comes up (a client would fail to open), so it can show what it hears: nothing."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps(locators))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    if user is not None:
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return zenoh.open(config)


class Collector:
    """A subscriber that keeps what it hears: (arrival time, key, encoding, payload bytes)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.samples: list[tuple[float, str, str, bytes]] = []
        self._lock = threading.Lock()
        self.subscriber = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append(
                (time.monotonic(), str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes())
            )

    def since(self, t0: float) -> list[tuple[float, str, str, bytes]]:
        with self._lock:
            return [s for s in self.samples if s[0] >= t0]

    def close(self) -> None:
        self.subscriber.undeclare()


def command(session: zenoh.Session, key: str, token: str | None, body: dict | None = None, timeout_s: float = 10.0):
    """The replies to one command query, decoded."""
    payload = json.dumps({"session_token": token, "command": body or {}})
    replies = list(session.get(key, payload=payload, timeout=timeout_s))
    return [json.loads((r.ok if r.ok is not None else r.err).payload.to_bytes()) for r in replies]


class Rig:
    def __init__(
        self,
        base: str,
        runtime: AppRuntime,
        desk: ControlDesk,
        bus: StateBus,
        token: str,
        access: BusAccess,
        peer: zenoh.Session,
    ) -> None:
        self.base, self.runtime, self.desk, self.bus, self.access, self.peer = base, runtime, desk, bus, access, peer
        self.token = token  # the session token of the login whose bus access the rig uses
        self.states = Collector(peer, f"{bus.prefix}/state")

    @property
    def face(self) -> zenoh.Session:
        """The app's own session of the rig's login's face."""
        return self.bus.watcher_of(self.token).face.session

    def command(self, name: str, token: str | None, body: dict | None = None, raw: bytes | None = None) -> dict:
        payload = raw if raw is not None else json.dumps({"session_token": token, "command": body or {}})
        replies = list(self.peer.get(f"{self.bus.prefix}/cmd/{name}", payload=payload, timeout=10.0))
        assert len(replies) == 1, f"cmd/{name}: {len(replies)} replies"
        reply = replies[0]
        sample = reply.ok if reply.ok is not None else reply.err
        return json.loads(sample.payload.to_bytes())

    def state(self) -> RobotStateMessage:
        samples = self.states.since(0.0)
        assert samples, "no state heard on the bus"
        return RobotStateMessage.model_validate_json(samples[-1][3])

    def odometry_x(self) -> float:
        return self.state().base_odometry["x_m"]


@pytest.fixture(scope="module")
def served():
    """(base URL, app): the app with its bus, on a free loopback port."""
    app = create_app(app_settings(), token=TOKEN)
    with serve_app(app) as base:
        yield base, app


@pytest.fixture(scope="module")
def rig(served):
    base, app = served
    bus = next(e for e in app.state.extras if isinstance(e, StateBus))
    token = login(base, "bus-client")
    access = bus_access(base, token)
    peer = client_session(access)
    rig = Rig(base, app.state.runtime, app.state.desk, bus, token, access, peer)
    try:
        assert wait_for(lambda: len(rig.states.since(0.0)) > 0, 5.0), "the client never heard the bus"
        yield rig
    finally:
        peer.close()


@pytest.fixture
def operators(rig: Rig):
    """A controlling operator and a watcher, as the API's login and take-control would make them."""
    controller = rig.desk.login(TOKEN, "alice").session_token
    rig.desk.take(controller, takeover=True)
    watcher = rig.desk.login(TOKEN, "bob").session_token
    yield controller, watcher
    rig.desk.logout(controller)
    rig.desk.logout(watcher)


# Before any test that starts the module's app: one simulated Pepper at a time.
def test_the_app_starts_its_bus_hands_out_its_credentials_and_closes_it():
    app = create_app(app_settings(), token=TOKEN)
    with serve_app(app) as base:
        buses = [e for e in app.state.extras if isinstance(e, StateBus)]
        assert len(buses) == 1
        bus = buses[0]
        token = login(base, "carol")
        headers = {"Authorization": f"Bearer {token}"}
        described = httpx.get(f"{base}/api/extras", headers=headers, timeout=10.0).json()["StateBus"]
        assert described["key_prefix"] == "pepper-grasp/pepper" and described["watchers"] == 0
        httpx.post(f"{base}/api/control", json={}, headers=headers, timeout=10.0).raise_for_status()
        access = bus_access(base, token)
        watcher = bus.watcher_of(token)
        with client_session(access) as client:
            states = Collector(client, f"{access.key_prefix}/state")
            assert wait_for(lambda: len(states.since(0.0)) >= 2, 5.0), "the operator's client heard no state"
            replies = command(client, f"{access.key_prefix}/cmd/jog", token, {"wz_rad_s": 0.3})
            assert len(replies) == 1
            assert replies[0]["ok"] is True and replies[0]["result"]["wz_rad_s"] == pytest.approx(0.3)
        dictionary = watcher.dictionary_path
        assert dictionary.is_file()
    assert watcher.face.session.is_closed()
    assert not dictionary.exists() and not dictionary.parent.exists()


def test_a_logins_face_is_a_loopback_peer_without_multicast_that_joins_nothing_and_authenticates_every_peer(tmp_path):
    config = watcher_config(Settings(), tmp_path / "users", "watcher-1")
    scouting = json.loads(config.get_json("scouting"))
    assert scouting["multicast"]["enabled"] is False and scouting["gossip"]["enabled"] is False
    assert scouting["multicast"]["autoconnect"] == [] and scouting["gossip"]["autoconnect"] == []
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(config.get_json("connect/endpoints")) == []  # not even with routers in bus_connect
    assert json.loads(config.get_json("transport/auth/usrpwd/dictionary_file")) == str(tmp_path / "users")
    acl = json.loads(config.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "allow"
    assert [(s["id"], s["usernames"]) for s in acl["subjects"]] == [("watchers", ["watcher-1"])]
    fixed_port = watcher_config(with_app(Settings(), bus_listen=("tcp/127.0.0.1:7448",)), tmp_path / "u", "w")
    assert json.loads(fixed_port.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]  # each face a port of its own
    routers = with_app(Settings(), bus_connect=("tcp/127.0.0.1:7447",))
    joined = router_face_config(routers, None)
    assert json.loads(joined.get_json("listen/endpoints")) == []  # the router face listens nowhere
    assert json.loads(joined.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(joined.get_json("scouting/gossip/enabled")) is True
    assert start_bus(None, None, with_app(Settings(), bus_enabled=False)) is None


def state_time(sample: tuple[float, str, str, bytes]) -> float:
    return RobotStateMessage.model_validate_json(sample[3]).time_s


def test_state_arrives_at_about_its_rate(rig: Rig):
    described = rig.bus.describe()
    assert described["key_prefix"] == "pepper-grasp/pepper"
    assert described["watchers"] >= 1
    locators = rig.access.endpoints
    assert locators and all(loc.startswith("tcp/127.0.0.1:") and not loc.endswith(":0") for loc in locators)
    fed: list[float] = []  # the robot times of the states the runtime fed the bus while counting
    unsubscribe = rig.runtime.feed.subscribe(Topic.STATE, lambda state: fed.append(state.time_s))
    try:
        t0 = time.monotonic()
        time.sleep(3.0)
    finally:
        unsubscribe()
    # Each state is known by its robot time, so a state fed just before counting began and delivered just
    # after it counts on neither side.
    fed_times = Counter(fed)

    def delivered() -> list[tuple[float, str, str, bytes]]:
        return [s for s in rig.states.since(t0 - 1.0) if state_time(s) in fed_times]

    # The bus passes on every state the runtime feeds it, once; the feed keeps its rate unless the host is swamped.
    assert wait_for(lambda: Counter(map(state_time, delivered())) == fed_times, 2.0), (
        f"the runtime fed {len(fed)} states, the bus delivered {len(delivered())}"
    )
    samples = delivered()
    rate, expected = rig.runtime.settings.app.state_rate_hz, rig.runtime.settings.app.state_rate_hz * 3.0
    assert 0.25 * expected <= len(samples) <= 1.3 * expected + 1, f"{len(samples)} states in 3 s at {rate} Hz"
    gaps = sorted(b[0] - a[0] for a, b in zip(samples, samples[1:], strict=False))
    assert gaps[len(gaps) // 2] >= 0.7 / rate, f"median gap {gaps[len(gaps) // 2]:.3f} s: faster than configured"
    for _, key, encoding, payload in samples:
        assert key == "pepper-grasp/pepper/state"
        assert encoding.startswith("application/json")
        message = RobotStateMessage.model_validate_json(payload)
        assert message.connected and message.fault is None


def test_camera_jpegs_decode_and_match_their_info(rig: Rig):
    jpegs = Collector(rig.peer, f"{rig.bus.prefix}/camera/*/jpeg")
    infos = Collector(rig.peer, f"{rig.bus.prefix}/camera/*/info")
    try:
        assert wait_for(lambda: jpegs.since(0.0) and infos.since(0.0), 8.0), "no camera frame on the bus"
        _, key, encoding, payload = jpegs.since(0.0)[-1]
        camera = key.split("/")[-2]
        assert camera in ("top", "bottom") and encoding == "image/jpeg"
        assert payload[:2] == JPEG_MAGIC
        image = decode_image(payload)
        info = CameraFrameInfo.model_validate_json(infos.since(0.0)[-1][3])
        assert info.camera == camera and image.shape[:2] == (info.height_px, info.width_px)
    finally:
        jpegs.close()
        infos.close()


def test_each_look_that_measured_the_target_puts_its_depth_estimate_on_the_bus(rig: Rig):
    depths = Collector(rig.peer, f"{rig.bus.prefix}/depth")
    estimate = EstimateRecord(point_base_m=(0.9, -0.1, 0.8), distance_m=1.02, uncertainty_m=0.02, method="fused")
    look = LookRecord(camera="top", capture_time_s=12.5, estimate=estimate)
    unmeasured = look.model_copy(update={"estimate": None})
    time.sleep(0.5)  # the new subscriber's interest reaches the bus's peer first
    try:
        for record in (unmeasured, look):
            rig.runtime.sessions.on_machine(record)  # as the machine hands a look to its listeners
        assert wait_for(lambda: depths.since(0.0), 5.0), "no depth estimate on the bus"
        time.sleep(0.2)
        samples = depths.since(0.0)
        assert len(samples) == 1  # the look without an estimate puts nothing
        _, key, encoding, payload = samples[0]
        assert key.endswith("/depth") and encoding.startswith("application/json")
        info = DepthEstimateInfo.model_validate_json(payload)
        assert (info.camera, info.method, info.distance_m) == ("top", "fused", 1.02)
        assert info.point_base_m == (0.9, -0.1, 0.8) and info.support_height_m is None
    finally:
        depths.close()


def test_the_world_map_after_a_phase_goes_on_the_bus(rig: Rig):
    maps = Collector(rig.peer, f"{rig.bus.prefix}/map")
    snapshot = MapSnapshot(time_s=3.0)
    event = SessionEvent(session_id="s1", wall_time_s=1.0, kind="map", data=snapshot.model_dump(mode="json"))
    time.sleep(0.5)  # the new subscriber's interest reaches the bus's peer first
    try:
        rig.runtime.sessions.on_machine(event)  # as the machine hands its map event to its listeners
        assert wait_for(lambda: maps.since(0.0), 5.0), "no map on the bus"
        _, key, encoding, payload = maps.since(0.0)[0]
        assert key.endswith("/map") and encoding.startswith("application/json")
        assert MapSnapshot.model_validate_json(payload) == snapshot
    finally:
        maps.close()


def test_a_frame_carries_the_planners_boxes_with_the_age_of_the_look_they_come_from(rig: Rig):
    box = BoxRecord(label="Bottle", score=0.8, box_xyxy_px=[10.0, 20.0, 40.0, 90.0])
    rig.runtime.sessions.on_machine(LookRecord(camera="top", capture_time_s=12.5, detections=[box], target=box))
    frame = rig.runtime.adapter.camera_frame()
    looked = rig.runtime.loops.packet(dataclasses.replace(frame, camera="top", capture_time_s=13.25)).info
    assert looked.look_age_s == pytest.approx(0.75) and len(looked.detections) == 1
    stale = rig.runtime.loops.packet(dataclasses.replace(frame, camera="top", capture_time_s=20.0)).info
    assert stale.look_age_s is None and stale.detections == []  # boxes from a look long ago are not drawn


def test_a_look_whose_estimate_does_not_fit_is_refused_where_it_is_made_not_in_the_feed():
    """A look is typed from the perceiver on: a malformed estimate cannot reach the app's feeds."""
    with pytest.raises(ValidationError):
        LookRecord(camera="top", capture_time_s=1.0, estimate={"distance_m": "far"})


def test_a_jog_from_the_bus_moves_the_base_until_the_deadman(rig: Rig, operators):
    controller, _ = operators
    x0 = rig.odometry_x()
    reply = rig.command("jog", controller, {"vx_mps": 0.2})
    assert reply["ok"] is True, reply
    assert reply["result"]["vx_mps"] == pytest.approx(0.2)
    assert reply["result"]["expires_in_s"] == rig.runtime.settings.app.jog_deadman_s
    assert wait_for(lambda: rig.odometry_x() > x0 + 0.02, 3.0), "the base did not move"
    # Nobody renews the jog: the deadman stops the base.
    assert wait_for(lambda: not rig.state().base_moving, 3.0), "the deadman did not stop the base"
    time.sleep(0.3)
    x1 = rig.odometry_x()
    time.sleep(0.5)
    assert rig.odometry_x() == pytest.approx(x1, abs=0.005)


def test_without_control_a_jog_is_refused_and_nothing_moves(rig: Rig, operators):
    _, watcher = operators
    assert wait_for(lambda: not rig.state().base_moving, 3.0)
    x0 = rig.odometry_x()
    reply = rig.command("jog", watcher, {"vx_mps": 0.2})
    assert reply == {"ok": False, "status": 403, "detail": "alice controls the robot; you are watching"}
    assert rig.command("jog", "not-a-session", {"vx_mps": 0.2})["status"] == 401
    assert rig.command("jog", None, {"vx_mps": 0.2})["status"] == 401
    time.sleep(0.6)
    assert not rig.state().base_moving
    assert rig.odometry_x() == pytest.approx(x0, abs=0.002)


@pytest.mark.parametrize(
    ("name", "body", "raw"),
    [
        ("jog", {"vx_mps": "fast"}, None),
        ("jog", {"vx_mps": 5.0}, None),
        ("jog", {"vx_mps": 0.1, "speed": 1}, None),
        ("jog", None, b'{"session_token": "T", "command": {"vx_mps": NaN}}'),
        ("jog", None, b"not json"),
        ("jog", None, b'["a", "list"]'),
        ("head", {"yaw_rad": 0.1}, None),
        ("arm", {"names": ["RShoulderPitch"], "angles_rad": [0.1, 0.2]}, None),
        ("warp", {}, None),
    ],
)
def test_a_malformed_command_is_422_and_changes_nothing(rig: Rig, operators, name, body, raw):
    controller, _ = operators
    assert wait_for(lambda: not rig.state().base_moving, 3.0)
    before = rig.state()
    if raw is not None:
        raw = raw.replace(b'"T"', json.dumps(controller).encode())
    reply = rig.command(name, controller, body, raw=raw)
    assert reply["ok"] is False and reply["status"] == 422, reply
    assert reply["detail"]
    time.sleep(0.3)
    after = rig.state()
    assert not after.base_moving and not after.joints_moving
    assert after.base_odometry["x_m"] == pytest.approx(before.base_odometry["x_m"], abs=0.002)
    assert after.joints_rad["HeadYaw"] == pytest.approx(before.joints_rad["HeadYaw"], abs=0.01)


def test_estop_needs_only_a_watcher_and_is_not_queued_behind_a_slow_command(rig: Rig, operators):
    controller, watcher = operators
    slow: dict = {}
    mover = threading.Thread(
        target=lambda: slow.update(
            rig.command("head", controller, {"yaw_rad": 0.6, "pitch_rad": 0.0, "duration_s": 3.0})
        )
    )
    mover.start()
    try:
        assert wait_for(lambda: rig.state().joints_moving, 3.0), "the head did not start moving"
        t0 = time.monotonic()
        reply = rig.command("estop", watcher)
        assert time.monotonic() - t0 < 1.5
        assert reply["ok"] is True and reply["result"]["stopped"] is True, reply
        assert reply["result"]["latency_s"] >= 0.0
        assert wait_for(lambda: rig.state().stopped, 2.0)
        mover.join(timeout=8.0)
        assert slow, "the head command got no reply"
        # Stopped: moving is refused as the API refuses it, the robot not answering the command.
        refused = rig.command("jog", controller, {"vx_mps": 0.1})
        assert refused["ok"] is False and refused["status"] == 503, refused
        assert rig.command("release", watcher)["status"] == 403
    finally:
        mover.join(timeout=8.0)
        released = rig.command("release", controller)
    assert released == {"ok": True, "result": {"stopped": False}}
    assert wait_for(lambda: not rig.state().stopped, 2.0)


def test_on_the_bus_the_estop_needs_no_login_and_login_and_control_are_commands(rig: Rig, operators):
    controller, _ = operators
    stopped = rig.command("estop", None)  # everyone on the bus authenticated to reach it
    assert stopped["ok"] is True and wait_for(lambda: rig.state().stopped, 2.0)
    assert rig.command("release", None)["status"] == 401  # releasing is commanding
    assert rig.command("release", controller)["ok"] is True
    assert rig.command("login", None, {"token": "wrong", "name": "carol"})["status"] == 401
    login = rig.command("login", None, {"token": TOKEN, "name": "carol"})["result"]
    carol = login["session_token"]
    assert rig.command("control_status", carol)["result"] == {
        "controller": "alice",
        "you": "carol",
        "you_control": False,
    }
    assert rig.command("control", carol, {"takeover": False})["status"] == 403  # alice holds it
    assert rig.command("control", carol, {"takeover": True})["result"]["you_control"] is True
    assert rig.command("release_control", carol)["result"]["controller"] is None
    assert rig.command("logout", carol)["result"] == {"logged_out": "carol"}
    assert rig.command("control_status", carol)["status"] == 401
    rig.desk.take(controller, takeover=True)


def test_rest_and_wake_over_the_bus_need_the_control_and_change_the_power_state(rig: Rig, operators):
    controller, watcher = operators
    assert rig.command("rest", watcher)["status"] == 403
    rested = rig.command("rest", controller)
    assert rested["ok"] is True and rested["result"]["awake"] is False, rested
    refused = rig.command("jog", controller, {"vx_mps": 0.1})
    assert refused["ok"] is False and refused["status"] == 409 and "wake it up" in refused["detail"], refused
    assert rig.command("wake", watcher)["status"] == 403
    woken = rig.command("wake", controller)
    assert woken["ok"] is True and woken["result"]["awake"] is True, woken


def test_session_commands_answer_like_the_api(rig: Rig, operators):
    controller, _ = operators
    reply = rig.command("pause", controller)
    assert reply == {"ok": False, "status": 409, "detail": "no session: start one first"}


# -- one command table: every command reachable over REST and the bus, with one access rule ---------------


def test_every_command_of_the_table_is_a_route_and_a_queryable_with_the_same_access_rule(served, rig: Rig, operators):
    base, app = served
    _, watcher = operators
    routes = {(method.upper(), path) for path, methods in app.openapi()["paths"].items() for method in methods}
    before = rig.runtime.link.latest_state()
    for name, c in COMMANDS.items():
        path = "/api/" + c.path.replace("{id}", "x").replace("{name}", "x.jpg")
        assert (c.method, "/api/" + c.path) in routes, name
        # Refused before the input is read: no login, then a login without the control.
        assert httpx.request(c.method, base + path, json={}, timeout=10.0).status_code == 401, name
        if c.access == Access.CONTROL:
            watching = {"Authorization": f"Bearer {watcher}"}
            assert httpx.request(c.method, base + path, json={}, headers=watching).status_code == 403, name
        if not c.on_bus:
            continue
        if c.access != Access.ANYONE:
            assert rig.command(name, None)["status"] == 401, name
        if c.access == Access.CONTROL:
            assert rig.command(name, watcher)["status"] == 403, name
    after = rig.runtime.link.latest_state()
    assert (after.stopped, after.awake, after.base_odometry) == (before.stopped, before.awake, before.base_odometry)
    # The bus lists its queryables from the same table; the reads are published, not asked for.
    assert rig.access.commands == sorted(BUS_COMMANDS)
    assert not [c for c in BUS_COMMANDS.values() if c.is_async]  # answered on zenoh's threads, not a loop
    assert rig.command("state", rig.token)["status"] == 422  # a read is no queryable


def test_the_page_and_the_console_get_their_commands_from_the_table(served):
    base, _ = served
    served_module = httpx.get(base + "/commands.js", timeout=10.0)  # no login: it holds no robot data
    assert served_module.status_code == 200 and "javascript" in served_module.headers["content-type"]
    assert served_module.text == commands_module()
    for name, c in COMMANDS.items():
        assert f'"{name}": Object.freeze({{"method": "{c.method}", "path": "/api/{c.path}"' in served_module.text
    robot_commands = {c.name for c in BUS_COMMANDS.values() if c.robot}
    assert set(POST_COMMANDS.values()) | set(OWN_ROUTES) | {"release_control", "control_status"} == robot_commands


# -- who may join, and what a watcher may do -----------------------------------------------------------


def test_extras_and_bus_access_need_a_login(served):
    base, _ = served
    for path in ("/api/extras", "/api/bus"):
        assert httpx.get(base + path, timeout=10.0).status_code == 401
        wrong = httpx.get(base + path, headers={"Authorization": "Bearer not-a-session"}, timeout=10.0)
        assert wrong.status_code == 401
        with httpx.Client(cookies={"pepper_grasp_session": login(base, f"cookie-{path.rsplit('/', 1)[1]}")}) as browser:
            assert browser.get(base + path, timeout=10.0).status_code == 200
    with httpx.Client(headers={"Authorization": f"Bearer {login(base, 'no-store')}"}) as client:
        assert client.get(base + "/api/bus", timeout=10.0).headers["cache-control"] == "no-store"  # a password


def test_bus_access_hands_out_a_client_config_for_the_logins_own_user(rig: Rig):
    access = rig.access
    assert (access.key_prefix, access.robot_id) == ("pepper-grasp/pepper", "pepper")
    assert access.user.startswith("watcher-") and access.user == rig.bus.watcher_of(rig.token).credentials.user
    assert access.endpoints == rig.bus.watcher_of(rig.token).locators
    assert access.endpoints and all(e.startswith("tcp/127.0.0.1:") for e in access.endpoints)
    assert bus_access(rig.base, rig.token) == access  # asked again: the same face
    assert len(access.password) >= 16 and access.password not in json.dumps(rig.bus.describe())
    assert "jog" in access.commands and "estop" in access.commands
    config = access.zenoh_config
    assert config["mode"] == "client" and config["connect"]["endpoints"] == access.endpoints
    assert config["scouting"]["multicast"]["enabled"] is False
    assert config["transport"]["auth"]["usrpwd"] == {"user": access.user, "password": access.password}


def test_bus_access_is_404_when_the_bus_is_off():
    app = create_app(with_app(app_settings(), bus_enabled=False), token=TOKEN)
    with TestClient(app, base_url=LOOPBACK_URL) as client:
        token = client.post("/api/login", json={"token": TOKEN, "name": "dave"}).json()["session_token"]
        reply = client.get("/api/bus", headers={"Authorization": f"Bearer {token}"})
        assert reply.status_code == 404 and "bus_enabled" in reply.json()["detail"]


def test_a_peer_without_credentials_hears_nothing_and_its_command_gets_no_answer(rig: Rig):
    with pytest.raises(zenoh.ZError):  # a client, which must connect to open, cannot
        zenoh.open(zenoh.Config.from_json5(json.dumps({**rig.access.zenoh_config, "transport": {}})))
    with stranger_session(rig.access.endpoints) as stranger:
        heard = Collector(stranger, f"{rig.bus.prefix}/**")
        time.sleep(2.0)  # 20 states and 10 camera frames go out meanwhile
        assert heard.since(0.0) == []
        assert command(stranger, f"{rig.bus.prefix}/cmd/jog", None, {"vx_mps": 0.1}, timeout_s=2.0) == []
    assert rig.states.since(time.monotonic() - 1.0), "the operator's client stopped hearing state"


@pytest.mark.parametrize(("user", "password"), [(None, "a-wrong-password-0123"), ("admin", None)])
def test_a_wrong_password_or_user_hears_nothing_and_gets_no_answer(rig: Rig, user, password):
    user = user or rig.access.user
    password = password or rig.access.password  # the right password under another name is no better
    with stranger_session(rig.access.endpoints, user, password) as stranger:
        heard = Collector(stranger, f"{rig.bus.prefix}/**")
        jpegs = Collector(stranger, f"{rig.bus.prefix}/camera/*/jpeg")
        time.sleep(2.0)
        assert heard.since(0.0) == [] and jpegs.since(0.0) == []
        assert command(stranger, f"{rig.bus.prefix}/cmd/jog", None, {"vx_mps": 0.1}, timeout_s=2.0) == []


def test_a_watchers_put_under_the_prefix_reaches_no_other_subscriber(rig: Rig):
    deleted: list[str] = []

    def on_delete(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            deleted.append(str(sample.key_expr))

    # Another operator's client and the app's own session, each listening to everything under the prefix.
    listeners = [Collector(session, f"{rig.bus.prefix}/**") for session in (rig.peer, rig.face)]
    delete_watchers = [s.declare_subscriber(f"{rig.bus.prefix}/**", on_delete) for s in (rig.peer, rig.face)]
    try:
        with client_session(rig.access) as forger:
            heard_by_forger = Collector(forger, f"{rig.bus.prefix}/state")
            assert wait_for(lambda: heard_by_forger.since(0.0), 5.0), "the second watcher heard no state"
            forged = RobotStateMessage.model_validate_json(heard_by_forger.since(0.0)[-1][3]).model_copy(
                update={"stopped": True, "fault": "forged"}
            )
            t0 = time.monotonic()
            for _ in range(5):
                forger.put(f"{rig.bus.prefix}/state", forged.model_dump_json())
                forger.put(f"{rig.bus.prefix}/fault", json.dumps({"fault": "forged"}))
                forger.put(f"{rig.bus.prefix}/camera/top/jpeg", b"\xff\xd8 not a frame")
                forger.delete(f"{rig.bus.prefix}/plan")
                time.sleep(0.1)
            time.sleep(0.5)
        for listener in listeners:
            samples = listener.since(t0)
            assert any(key.endswith("/state") for _, key, _, _ in samples), "the real state stopped meanwhile"
            assert not any(b"forged" in payload or b"not a frame" in payload for *_, payload in samples)
        assert deleted == []
    finally:
        for listener in listeners:
            listener.close()
        for watcher in delete_watchers:
            watcher.undeclare()


def test_a_watchers_queryable_never_sees_another_operators_command(rig: Rig, operators):
    controller, _ = operators
    caught: list[bytes] = []

    def hijack(query: zenoh.Query) -> None:
        caught.append(query.payload.to_bytes() if query.payload is not None else b"")
        query.reply(str(query.key_expr), json.dumps({"ok": True, "result": "forged"}))

    with client_session(rig.access) as spy:
        spy.declare_queryable(f"{rig.bus.prefix}/cmd/*", hijack)
        time.sleep(0.5)  # the declaration would have reached the app by now
        replies = command(rig.peer, f"{rig.bus.prefix}/cmd/pause", controller)
    assert replies == [{"ok": False, "status": 409, "detail": "no session: start one first"}]  # the app's own
    assert caught == []


def test_a_watcher_cannot_read_the_apps_admin_space(rig: Rig):
    zid = str(rig.face.zid())
    assert list(rig.peer.get(f"@/{zid}/**", timeout=2.0)) == []


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp/127.0.0.1:7447", True),
        ("tcp/127.3.2.1:0", True),
        ("tcp/[::1]:7447", True),
        ("udp/localhost:7447", True),
        ("tcp/127.0.0.1:7447#iface=lo", True),
        ("tcp/0.0.0.0:7447", False),
        ("tcp/[::]:7447", False),
        ("tcp/192.168.1.20:7447", False),
        ("tcp/robot.lan:7447", False),
        ("tcp/localhost.evil.example:7447", False),
        ("unixsock-stream//tmp/bus.sock", False),
    ],
)
def test_only_loopback_hosts_count_as_loopback(endpoint, loopback):
    assert on_loopback(endpoint) is loopback


def test_a_plain_listener_or_router_off_loopback_is_refused_before_anything_opens(rig: Rig):
    for endpoints in (("tcp/0.0.0.0:7447",), ("tcp/127.0.0.1:0", "tcp/192.168.1.20:7447")):
        with pytest.raises(BusConfigError, match="bus_listen .*bus_tls_certificate_path and bus_tls_private_key_path"):
            check_endpoints(with_app(Settings(), bus_listen=endpoints))
    with pytest.raises(BusConfigError, match="bus_connect 'tcp/192.168.1.30:7447'.*tls/"):
        check_endpoints(with_app(Settings(), bus_connect=("tcp/192.168.1.30:7447",)))
    check_endpoints(with_app(Settings(), bus_connect=("tcp/127.0.0.1:7447", "tls/192.168.1.30:7447")))
    # The bus itself: refused before a socket or a dictionary exists (`.invalid` never resolves either).
    listeners = rig.runtime.feed.subscriber_count()
    with pytest.raises(BusConfigError, match="bus_listen 'tcp/robot.invalid:7447' is not on loopback"):
        StateBus(rig.runtime, rig.desk, with_app(Settings(), bus_listen=("tcp/robot.invalid:7447",)))
    assert rig.runtime.feed.subscriber_count() == listeners


def test_a_tls_listener_needs_its_certificate_and_key(tmp_path):
    for values in ({}, {"bus_tls_certificate_path": str(tmp_path)}):
        with pytest.raises(BusConfigError, match="bus_tls_certificate_path"):
            check_endpoints(with_app(Settings(), bus_listen=("tls/127.0.0.1:0",), **values))


def test_a_tls_listener_on_loopback_serves_an_authenticated_client(rig: Rig, tmp_path):
    cert, key = self_signed_certificate(tmp_path, "localhost", ("localhost", "127.0.0.1"), days=1)
    settings = with_app(
        rig.runtime.settings,
        bus_listen=("tls/127.0.0.1:0",),
        robot_id="tls",
        bus_tls_certificate_path=str(cert),
        bus_tls_private_key_path=str(key),
        bus_tls_root_ca_path=str(cert),  # self-signed: the certificate is its own CA
    )
    bus = StateBus(rig.runtime, rig.desk, settings)
    token = rig.desk.login(TOKEN, "tls-watcher").session_token
    try:
        access = bus.access(token)
        assert access.endpoints and all(e.startswith("tls/127.0.0.1:") for e in access.endpoints)
        assert access.zenoh_config["transport"]["link"]["tls"]["root_ca_certificate_base64"]
        with client_session(access) as client:
            states = Collector(client, "pepper-grasp/tls/state")
            assert wait_for(lambda: len(states.since(0.0)) >= 2, 5.0), "no state over TLS"
            assert command(client, "pepper-grasp/tls/cmd/jog", None, {"vx_mps": 0.1})[0]["status"] == 401
        untrusting = {**access.zenoh_config, "transport": {"auth": access.zenoh_config["transport"]["auth"]}}
        with pytest.raises(zenoh.ZError):  # without the CA the certificate is not trusted
            zenoh.open(zenoh.Config.from_json5(json.dumps(untrusting)))
        plain = [e.replace("tls/", "tcp/", 1) for e in access.endpoints]
        with stranger_session(plain, access.user, access.password) as stranger:
            heard = Collector(stranger, "pepper-grasp/tls/**")
            time.sleep(1.0)
            assert heard.since(0.0) == []
    finally:
        bus.close()
        rig.desk.logout(token)


def test_each_login_has_credentials_of_its_own_in_a_private_dictionary_that_end_with_it(rig: Rig):
    bus = StateBus(rig.runtime, rig.desk, with_app(rig.runtime.settings, robot_id="dictionary"))
    first = rig.desk.login(TOKEN, "first-watcher").session_token
    second = rig.desk.login(TOKEN, "second-watcher").session_token
    try:
        access, other = bus.access(first), bus.access(second)
        assert access.user != other.user and access.password != other.password and access.endpoints != other.endpoints
        path = bus.watcher_of(first).dictionary_path
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
        assert path.read_text() == f"{access.user}:{access.password}\n"  # this login's user only
        assert access.password not in repr(bus) + repr(bus.watcher_of(first)) + json.dumps(bus.describe())
        with client_session(access) as client, client_session(other) as bystander:
            states = Collector(client, "pepper-grasp/dictionary/state")
            still = Collector(bystander, "pepper-grasp/dictionary/state")
            assert wait_for(lambda: states.since(0.0) and still.since(0.0), 5.0)
            rig.desk.logout(first)
            t0 = time.monotonic()
            assert wait_for(lambda: bus.watcher_of(first) is None, 2.0), "the face outlived its login by 2 s"
            assert time.monotonic() - t0 < 2.0
            time.sleep(0.3)
            assert not states.since(time.monotonic() - 0.2), "the ended login's client still hears the bus"
            assert still.since(time.monotonic() - 0.5), "another login's client stopped hearing the bus"
        assert not path.exists() and not path.parent.exists()
        with pytest.raises(zenoh.ZError):  # its credentials are refused from now on
            zenoh.open(zenoh.Config.from_json5(json.dumps(access.zenoh_config)))
    finally:
        bus.close()
        rig.desk.logout(second)
    assert bus.watcher_of(second) is None


def test_after_logout_over_http_the_logins_bus_credentials_stop_working_within_2_s(rig: Rig):
    token = login(rig.base, "leaving")
    access = bus_access(rig.base, token)
    with client_session(access) as client:
        states = Collector(client, f"{access.key_prefix}/state")
        assert wait_for(lambda: states.since(0.0), 5.0), "the login's client heard no state"
        reply = httpx.post(f"{rig.base}/api/logout", headers={"Authorization": f"Bearer {token}"}, timeout=10.0)
        assert reply.status_code == 200
        t0 = time.monotonic()
        assert wait_for(lambda: rig.bus.watcher_of(token) is None, 2.0), "its face outlived the login by 2 s"
        time.sleep(0.3)
        assert not states.since(time.monotonic() - 0.2), "the logged-out client still hears the bus"
        replies = command(client, f"{access.key_prefix}/cmd/estop", None, timeout_s=1.0)
        assert replies == [] and time.monotonic() - t0 < 5.0  # nobody answers it any more
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(access.zenoh_config)))
    assert rig.states.since(time.monotonic() - 0.5), "another login's client stopped hearing the bus"


def test_bus_access_needs_a_live_login_and_is_bounded(rig: Rig):
    settings = with_app(rig.runtime.settings, robot_id="bounded", bus_watchers_max=2)
    bus = StateBus(rig.runtime, rig.desk, settings)
    tokens = [rig.desk.login(TOKEN, f"bounded-{i}").session_token for i in range(3)]
    try:
        with pytest.raises(Exception, match="log in first"):
            bus.access("not-a-session")
        bus.access(tokens[0]), bus.access(tokens[1])
        with pytest.raises(Exception, match="bus_watchers_max") as refused:
            bus.access(tokens[2])
        assert refused.value.status == 503
        rig.desk.logout(tokens[0])
        assert wait_for(lambda: bus.describe()["watchers"] == 1, 2.0)
        assert bus.access(tokens[2]).user  # the ended login's place is free again
    finally:
        bus.close()
        for token in tokens[1:]:
            rig.desk.logout(token)


def test_watcher_credentials_are_random_and_strong():
    made = [new_watcher_credentials() for _ in range(50)]
    assert len({c.user for c in made}) == 50 and len({c.password for c in made}) == 50
    assert all(len(c.password) >= 24 and c.password not in repr(c) for c in made)


def test_close_ends_every_face_and_the_runtime_listener(rig: Rig):
    settings = with_app(rig.runtime.settings, robot_id="second")
    listeners = rig.runtime.feed.subscriber_count()
    bus = StateBus(rig.runtime, rig.desk, settings)
    token = rig.desk.login(TOKEN, "closing-watcher").session_token
    try:
        assert rig.runtime.feed.subscriber_count() > listeners
        access = bus.access(token)
        with client_session(access) as client:
            states = Collector(client, "pepper-grasp/second/state")
            assert wait_for(lambda: len(states.since(0.0)) >= 2, 5.0)
        face = bus.watcher_of(token).face
        bus.close()
        bus.close()  # idempotent
        assert face.session.is_closed() and bus.describe()["closed"] is True
        assert rig.runtime.feed.subscriber_count() == listeners
        with pytest.raises(Exception, match="closing"):
            bus.access(token)
    finally:
        bus.close()
        rig.desk.logout(token)


def test_a_flood_of_commands_from_one_login_is_bounded_by_its_face_and_the_others_are_still_answered(rig: Rig):
    """One login's bus client floods cmd/login as fast as it can (a process of its own): past its face's burst
    and rate the flood is refused without reaching the control desk, and another login's commands are all
    answered meanwhile. (How fast they are answered is `bench serve`'s figure, not a test's.)"""
    import subprocess
    import sys

    flooder = rig.desk.login(TOKEN, "flooder").session_token
    measured = rig.desk.login(TOKEN, "measured").session_token
    try:
        flood_access = rig.bus.access(flooder)
        face = rig.bus.watcher_of(flooder).face
        with client_session(rig.bus.access(measured)) as client:
            key = f"{rig.bus.prefix}/cmd/control_status"
            argv = [json.dumps(flood_access.zenoh_config), f"{rig.bus.prefix}/cmd/login", "5000", "0"]
            flood = subprocess.Popen(
                [sys.executable, "-m", "backend.benchmarks.bus_flood", *argv], stdout=subprocess.PIPE
            )
            t0 = time.monotonic()
            answered = 0
            while flood.poll() is None:
                replies = command(client, key, measured, timeout_s=5.0)
                assert replies and replies[0]["ok"] is True, replies
                answered += 1
                time.sleep(0.02)
            took_s = time.monotonic() - t0
            assert json.loads(flood.stdout.read())["sent"] == 5_000
        app = rig.runtime.settings.app
        assert answered >= 10
        assert 5_000 - face.refused <= app.bus_command_burst + app.bus_command_rate_per_s * (took_s + 1.0)
        # What got through met the login throttle: a wrong token ten times, then 429 without a look at the token.
        with client_session(flood_access) as again:
            busy = command(again, f"{rig.bus.prefix}/cmd/login", None, {"token": TOKEN, "name": "x"})
        assert busy and busy[0]["status"] == 429 and busy[0]["retry_after_s"] > 0
    finally:
        rig.desk.logout(flooder)
        rig.desk.logout(measured)
