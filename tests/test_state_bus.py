"""The state bus on real zenoh sessions over loopback, over the app's runtime on the simulated Pepper."""

from __future__ import annotations

import io
import json
import threading
import time
from collections.abc import Callable

import pytest
import zenoh
from fastapi.testclient import TestClient
from PIL import Image

from backend.app.bus import StateBus, start_bus, zenoh_config
from backend.app.control import ControlDesk
from backend.app.runtime import AppRuntime
from backend.app.schemas import CameraFrameInfo, DepthEstimateInfo, RobotStateMessage
from backend.app.server import create_app
from backend.config import Settings
from backend.planner.records import SessionEvent
from tests.conftest import free_loopback_port


def with_app(settings: Settings, **values) -> Settings:
    return settings.model_copy(update={"app": settings.app.model_copy(update=values)})


def listener_session(locators: list[str]) -> zenoh.Session:
    """A peer that listens nowhere and joins the bus at its locators: what an operator's tool would be."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps(locators))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(config)


def wait_for(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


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


class Rig:
    def __init__(self, runtime: AppRuntime, desk: ControlDesk, bus: StateBus, peer: zenoh.Session) -> None:
        self.runtime, self.desk, self.bus, self.peer = runtime, desk, bus, peer
        self.states = Collector(peer, f"{bus.prefix}/state")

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
def rig():
    settings = Settings()
    runtime = AppRuntime(settings, robot="sim")
    runtime.open()
    desk = ControlDesk("secret")
    bus = StateBus(runtime, desk, settings)
    peer = listener_session(bus.locators)
    rig = Rig(runtime, desk, bus, peer)
    try:
        assert wait_for(lambda: len(rig.states.since(0.0)) > 0, 5.0), "the listener never heard the bus"
        yield rig
    finally:
        peer.close()
        bus.close()
        runtime.close()


@pytest.fixture
def operators(rig: Rig):
    """A controlling operator and a watcher, as the API's login and take-control would make them."""
    controller = rig.desk.login("secret", "alice").session_token
    rig.desk.take(controller, takeover=True)
    watcher = rig.desk.login("secret", "bob").session_token
    yield controller, watcher
    rig.desk.release(controller)


def test_config_is_a_loopback_peer_without_multicast():
    config = json.loads(zenoh_config(Settings()).get_json("scouting"))
    assert config["multicast"]["enabled"] is False
    assert config["gossip"]["enabled"] is False
    assert json.loads(zenoh_config(Settings()).get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    joined = zenoh_config(with_app(Settings(), bus_connect=("tcp/127.0.0.1:7447",)))
    assert json.loads(joined.get_json("scouting/gossip/enabled")) is True
    assert start_bus(None, None, with_app(Settings(), bus_enabled=False)) is None


def test_state_arrives_at_about_its_rate(rig: Rig):
    described = rig.bus.describe()
    assert described["key_prefix"] == "pepper-grasp/pepper"
    assert described["locators"] and all(loc.startswith("tcp/127.0.0.1:") for loc in described["locators"])
    assert not any(loc.endswith(":0") for loc in described["locators"])
    published: list[float] = []
    unsubscribe = rig.runtime.subscribe(
        lambda topic, _: published.append(time.monotonic()) if topic == "state" else None
    )
    try:
        t0 = time.monotonic()
        time.sleep(3.0)
        t1 = time.monotonic()
    finally:
        unsubscribe()
    time.sleep(0.2)  # the last ones in flight
    fed = [t for t in published if t0 <= t < t1]
    samples = [s for s in rig.states.since(t0) if s[0] < t1 + 0.2]
    rate, expected = rig.runtime.settings.app.state_rate_hz, rig.runtime.settings.app.state_rate_hz * 3.0
    # The bus passes on every state the runtime feeds it; the feed keeps its rate unless the host is swamped.
    assert abs(len(samples) - len(fed)) <= 2, f"the runtime fed {len(fed)} states, the bus delivered {len(samples)}"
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
        image = Image.open(io.BytesIO(payload))
        image.load()
        assert image.format == "JPEG"
        info = CameraFrameInfo.model_validate_json(infos.since(0.0)[-1][3])
        assert info.camera == camera and image.size == (info.width_px, info.height_px)
    finally:
        jpegs.close()
        infos.close()


def test_each_look_that_measured_the_target_puts_its_depth_estimate_on_the_bus(rig: Rig):
    depths = Collector(rig.peer, f"{rig.bus.prefix}/depth")
    estimate = {"point_base_m": [0.9, -0.1, 0.8], "distance_m": 1.02, "uncertainty_m": 0.02, "method": "fused"}
    look = {"camera": "top", "capture_time_s": 12.5, "detections": [], "target": None, "estimate": estimate}
    unmeasured = {**look, "estimate": None}
    time.sleep(0.5)  # the new subscriber's interest reaches the bus's peer first
    try:
        for data in (unmeasured, look):
            event = SessionEvent(session_id="s1", wall_time_s=time.time(), kind="observation", data={"look": data})
            rig.runtime._on_machine(event)  # as the machine reports a look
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


def test_a_look_estimate_that_does_not_fit_the_schema_is_logged_and_its_event_still_goes_out(rig: Rig, caplog):
    topics: list[str] = []
    unsubscribe = rig.runtime.subscribe(lambda topic, _message: topics.append(topic))
    look = {"camera": "top", "capture_time_s": 1.0, "estimate": {"distance_m": "far"}}
    try:
        rig.runtime._on_machine(SessionEvent(session_id="s1", wall_time_s=0.0, kind="observation", data={"look": look}))
    finally:
        unsubscribe()
    assert "event" in topics and "depth" not in topics
    assert any("does not fit DepthEstimateInfo" in r.getMessage() for r in caplog.records)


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


def test_session_commands_answer_like_the_api(rig: Rig, operators):
    controller, _ = operators
    reply = rig.command("pause", controller)
    assert reply == {"ok": False, "status": 409, "detail": "no session: start one first"}


def test_close_frees_the_port_and_the_runtime_listener(rig: Rig):
    port = free_loopback_port()
    settings = with_app(rig.runtime.settings, bus_listen=(f"tcp/127.0.0.1:{port}",), robot_id="second")
    listeners = len(rig.runtime._listeners)
    first = StateBus(rig.runtime, rig.desk, settings)
    assert first.locators == [f"tcp/127.0.0.1:{port}"]
    assert len(rig.runtime._listeners) == listeners + 1
    first.close()
    first.close()  # idempotent
    assert first.session.is_closed() and first.describe()["closed"] is True
    assert len(rig.runtime._listeners) == listeners
    second = StateBus(rig.runtime, rig.desk, settings)  # the same port, free again
    peer = listener_session(second.locators)
    try:
        states = Collector(peer, "pepper-grasp/second/state")
        assert wait_for(lambda: len(states.since(0.0)) >= 2, 5.0)
    finally:
        peer.close()
        second.close()


def test_the_app_starts_and_closes_its_bus():
    settings = Settings()
    app = create_app(settings, token="secret")
    with TestClient(app) as client:
        buses = [e for e in app.state.extras if isinstance(e, StateBus)]
        assert len(buses) == 1
        bus = buses[0]
        described = client.get("/api/extras").json()["StateBus"]
        assert described["key_prefix"] == "pepper-grasp/pepper" and described["locators"] == bus.locators
        token = client.post("/api/login", json={"token": "secret", "name": "carol"}).json()["session_token"]
        client.post("/api/control", json={}, headers={"Authorization": f"Bearer {token}"}).raise_for_status()
        peer = listener_session(bus.locators)
        try:
            replies = list(
                peer.get(
                    "pepper-grasp/pepper/cmd/jog",
                    payload=json.dumps({"session_token": token, "command": {"wz_rad_s": 0.3}}),
                    timeout=10.0,
                )
            )
            reply = json.loads(replies[0].ok.payload.to_bytes())
            assert reply["ok"] is True and reply["result"]["wz_rad_s"] == pytest.approx(0.3)
        finally:
            peer.close()
    assert bus.session.is_closed()
