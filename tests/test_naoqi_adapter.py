"""The NAOqi adapter over a real libqi socket to a virtual Pepper: the contract, and the faults."""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import threading
import time
from contextlib import contextmanager

import pytest

qi = pytest.importorskip("qi")

from backend.config import NaoqiSettings  # noqa: E402
from backend.errors import RobotAsleepError, RobotConnectionError, RobotReplyError, RobotTimeoutError  # noqa: E402
from robot_adapters.naoqi.adapter import NaoqiRobotAdapter, decode_image_reply  # noqa: E402
from tests.contract.adapter_contract import AdapterContract, WatchdogContract  # noqa: E402
from tests.support.virtual_pepper import StartedAhead, virtual_pepper  # noqa: E402

FAST = NaoqiSettings(call_timeout_s=1.0, connect_timeout_s=5.0)


@pytest.fixture(scope="module")
def ahead():
    """Each test's robot is started while the test before it runs (a fresh one each, all the same)."""
    started = StartedAhead()
    yield started
    started.close()


@contextmanager
def woken_robot():
    """(process, URL, adapter) of a fresh virtual Pepper with the adapter connected and the robot awake."""
    with virtual_pepper() as (process, url):
        robot = NaoqiRobotAdapter(url, settings=FAST)
        robot.connect()
        try:
            robot.wake_up()  # connecting leaves Pepper in rest (Autonomous Life disabled)
            yield process, url, robot
        finally:
            robot.close()


@pytest.fixture
def woken(ahead):
    with ahead.take("woken", woken_robot) as made:
        yield made


@pytest.fixture
def adapter(woken):
    return woken[2]


@pytest.fixture
def endpoint(request, ahead):
    """(process, URL) of a fresh virtual Pepper; in a test that also has `adapter`, the adapter's robot."""
    if "adapter" in request.fixturenames:
        yield request.getfixturevalue("woken")[:2]
        return
    with ahead.take("endpoint", virtual_pepper) as made:
        yield made


@pytest.mark.slow
class TestNaoqiAdapterKeepsTheContract(AdapterContract, WatchdogContract):
    pass


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_nothing_listening_is_a_clear_error():
    robot = NaoqiRobotAdapter(f"tcp://127.0.0.1:{_free_port()}", settings=FAST)
    with pytest.raises(RobotConnectionError, match="nothing is listening"):
        robot.connect()


def test_tls_to_a_plain_port_names_naoqi_2_5(endpoint):
    port = endpoint[1].rsplit(":", 1)[1]
    robot = NaoqiRobotAdapter(f"tcps://127.0.0.1:{port}", password="secret", settings=FAST)
    with pytest.raises(RobotConnectionError, match="2.5"):
        robot.connect()


def test_the_tcps_path_with_credentials_through_a_tls_terminator():
    with virtual_pepper("tcps", password="the robot's password") as (_, url):
        assert url.startswith("tcps://")
        plain = NaoqiRobotAdapter(url.replace("tcps://", "tcp://"), settings=FAST)
        with pytest.raises((RobotConnectionError, RobotTimeoutError), match="2.9|tcps"):
            plain.connect()
        with pytest.raises(RobotConnectionError, match="password"):
            NaoqiRobotAdapter(url, settings=FAST).connect()
        robot = NaoqiRobotAdapter(url, password="the robot's password", settings=FAST)
        robot.connect()
        try:
            robot.wake_up()
            assert robot.state().awake
            robot.select_camera("top")
            assert robot.camera_frame().image_rgb.shape == (240, 320, 3)
            assert robot.interpolate_angles(["HeadYaw"], [0.3], 0.5).completed
        finally:
            robot.close()


def test_killing_the_endpoint_mid_move_is_reported_within_a_second(endpoint, adapter):
    process, _ = endpoint
    result = {}

    def move():
        try:
            adapter.move_to(1.5, 0.0, 0.0, timeout_s=20.0)
        except RobotConnectionError as error:
            result["error"], result["at"] = error, time.monotonic()

    thread = threading.Thread(target=move, daemon=True)
    thread.start()
    time.sleep(1.0)
    killed = time.monotonic()
    os.kill(process.pid, signal.SIGKILL)
    thread.join(timeout=5)
    assert "error" in result, "the move did not notice the drop"
    assert result["at"] - killed <= 1.0
    started = time.monotonic()
    with pytest.raises(RobotConnectionError, match="connect()"):
        adapter.set_angles(["HeadYaw"], [0.1], 0.5)
    assert time.monotonic() - started < 0.1  # fails fast, no waiting on a dead socket
    assert not adapter.heartbeat().connected


def test_a_frozen_endpoint_times_calls_out_and_the_watchdog_stops_the_base(endpoint, adapter):
    process, _ = endpoint
    adapter.move_toward(0.2, 0.0, 0.0)
    time.sleep(0.3)
    frozen = time.monotonic()
    os.kill(process.pid, signal.SIGSTOP)
    try:
        with pytest.raises(RobotTimeoutError):
            adapter.state()
        assert time.monotonic() - frozen < FAST.call_timeout_s + 0.5  # no hang
        health = adapter.heartbeat()
        assert "watchdog stopped motion" in (health.fault or "")
    finally:
        os.kill(process.pid, signal.SIGCONT)
    time.sleep(0.5)  # the queued stop runs as soon as the robot does
    first = adapter.state()
    time.sleep(0.3)
    second = adapter.state()
    assert not second.base_moving
    assert math.isclose(first.base_odometry.x_m, second.base_odometry.x_m, abs_tol=0.005)


def test_after_a_drop_reconnecting_is_explicit_and_works():
    with virtual_pepper() as (process, url):
        robot = NaoqiRobotAdapter(url, settings=FAST)
        robot.connect()
        robot._link.on_disconnected("simulated drop")  # the signal libqi fires when the link goes
        with pytest.raises(RobotConnectionError, match="reconnect"):
            robot.state()
        robot.connect()
        assert robot.state().time_s >= 0
        robot.close()


def test_connecting_leaves_the_robot_resting_as_autonomous_life_does_and_only_wake_up_stands_it_up():
    """Disabling Autonomous Life puts Pepper in rest; the adapter switches breathing off and never wakes the
    robot by itself: standing up moves the whole body, and that is the operator's call."""
    with virtual_pepper() as (_, url):
        robot = NaoqiRobotAdapter(url, settings=FAST)
        robot.connect()
        try:
            assert not robot.state().awake
            with pytest.raises(RobotAsleepError):
                robot.move_to(0.1, 0.0, 0.0)
            session = qi.Session()
            session.connect(url)
            assert session.service("ALAutonomousLife").getState() == "disabled"
            assert session.service("ALMotion").getBreathEnabled("Body") is False
            session.close()
            robot.wake_up()
            assert robot.state().awake
            assert robot.move_to(0.1, 0.0, 0.0).completed
        finally:
            robot.close()


@pytest.mark.parametrize(
    "reply",
    [
        None,
        [320, 240, 3, 11, 0, 0],
        [320, 240, 3, 11, 0, 0, b"\x00" * 100],
        [320, 240, 3, 11, 0, 0, "not bytes"],
        [320, 240, 1, 11, 0, 0, b"\x00" * 320 * 240],
        [320, 240, 3, 99, 0, 0, b"\x00" * 320 * 240 * 3],
        [320.0, 240, 3, 11, 0, 0, b"\x00" * 320 * 240 * 3],
    ],
)
def test_malformed_image_replies_are_refused(reply):
    with pytest.raises(RobotReplyError):
        decode_image_reply(reply)


def test_a_bgr_image_is_turned_into_rgb():
    pixel = bytes([10, 20, 30])
    image, stamp = decode_image_reply([1, 1, 3, 13, 5, 500000, pixel])
    assert image[0, 0].tolist() == [30, 20, 10] and stamp == 5.5


def test_a_malformed_image_over_the_wire_is_refused_not_decoded(tmp_path):
    import qi

    from backend.config import SimSettings
    from robot_adapters.sim.scenario import generate_world, load_scenario
    from robot_adapters.virtual_naoqi.services import OPTIONAL_IMAGE_SIGNATURE, ALVideoDevice, services_for

    class TruncatingVideoDevice(ALVideoDevice):
        """A camera service whose buffers come back a row short."""

        @qi.bind(OPTIONAL_IMAGE_SIGNATURE, (qi.String,))
        def getImageRemote(self, nameId):
            image = super().getImageRemote(nameId)
            if image is None:  # no image yet: null, as before
                return None
            reply = list(image)
            reply[6] = reply[6][: -reply[0] * 3]
            return tuple(reply)

    from robot_adapters.sim.session import SimSession

    with SimSession(
        generate_world(load_scenario(), 0), SimSettings(realtime_factor=1.0), tmp_path, watchdog=False
    ) as sim:
        sim.adapter.connect()
        services = services_for(sim.adapter)
        services["ALVideoDevice"] = qi.multiThreaded()(TruncatingVideoDevice)(sim.adapter)
        server = qi.Session()
        server.listenStandalone("tcp://127.0.0.1:0")
        for name, service in services.items():
            server.registerService(name, service)
        url = next(e for e in server.endpoints() if e.startswith("tcp://127.0.0.1"))
        robot = NaoqiRobotAdapter(url, settings=FAST)
        try:
            robot.connect()
            robot.select_camera("top")
            with pytest.raises(RobotReplyError, match="bytes for 320x240x2"):
                robot.camera_frame()
            assert robot.state().time_s > 0 and robot.heartbeat().connected  # the link itself is fine
        finally:
            robot.close()
            services["ALVideoDevice"].close()
            server.close()


def _raw_video(url: str):
    import qi

    session = qi.Session()
    session.connect(url)
    return session, session.service("ALVideoDevice")


def test_subscriptions_are_named_like_naoqis_and_past_six_give_null_images(endpoint):
    session, video = _raw_video(endpoint[1])
    try:
        handles = [video.subscribeCamera("probe", 0, 1, 11, 15) for _ in range(7)]
        assert handles == [f"probe_{n}" for n in range(7)]
        deadline = time.monotonic() + 5.0
        while video.getImageRemote("probe_0") is None and time.monotonic() < deadline:
            time.sleep(0.05)  # null until the stream's first image
        assert video.getImageRemote("probe_0") is not None
        assert video.getImageRemote("probe_6") is None  # the seventh of a name: null images
    finally:
        session.close()


def test_connecting_drops_the_subscriptions_a_dead_client_left_and_images_still_come(endpoint):
    session, video = _raw_video(endpoint[1])
    try:
        for _ in range(6):  # what six crashed runs of this app would leave
            video.subscribeCamera("pepper_grasp", 0, 1, 11, 15)
        video.subscribeCamera("someone_else", 1, 1, 11, 15)
        robot = NaoqiRobotAdapter(endpoint[1], settings=FAST)
        robot.connect()
        try:
            assert sorted(video.getSubscribers()) == ["someone_else_0"]
            robot.select_camera("top")
            assert robot.camera_frame().image_rgb.shape == (240, 320, 3)
            assert [h for h in video.getSubscribers() if h.startswith("pepper_grasp")] == ["pepper_grasp_0"]
        finally:
            robot.close()
    finally:
        session.close()


def test_reconnecting_again_and_again_never_runs_out_of_subscriptions(endpoint, adapter):
    for _ in range(8):
        adapter.select_camera("bottom")
        assert adapter.camera_frame().camera == "bottom"
        adapter.connect()  # over a live link: the old subscription is given back
    session, video = _raw_video(endpoint[1])
    try:
        assert len([h for h in video.getSubscribers() if h.startswith("pepper_grasp")]) <= 1
    finally:
        session.close()


def test_the_first_frame_after_switching_cameras_is_the_new_cameras(adapter):
    for camera in ("top", "bottom", "top", "bottom"):
        adapter.select_camera(camera)
        frame = adapter.camera_frame()  # null images right after the switch are asked again
        assert frame.camera == camera


def test_angle_interpolation_returns_when_its_trajectory_ends_and_the_adapter_waits_for_the_arm(endpoint, adapter):
    session, _ = _raw_video(endpoint[1])
    try:
        motion = session.service("ALMotion")
        goal = [1.2, -0.3]
        t0 = time.monotonic()
        motion.angleInterpolation(["RShoulderPitch", "RShoulderRoll"], goal, [0.6, 0.6], True)
        returned_s = time.monotonic() - t0
        commanded = motion.getAngles(["RShoulderPitch", "RShoulderRoll"], False)
        assert commanded == pytest.approx(goal, abs=1e-3)  # the command is at its goal when the call returns
        assert returned_s < 0.6 + 0.4  # the trajectory's time and the link's, not the arm's settling
    finally:
        session.close()
    command = adapter.interpolate_angles(["RShoulderPitch", "RShoulderRoll"], [0.5, -0.8], 0.6)
    measured = adapter.state().joints_rad
    assert command.completed
    assert (measured["RShoulderPitch"], measured["RShoulderRoll"]) == pytest.approx((0.5, -0.8), abs=0.011)


def test_the_naoqi_benchmark_prints_its_figures_as_json():
    import json
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-m", "backend.cli", "bench", "naoqi", "--json"], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["image_ms_median"] > 0 and report["call_ms_median"] > 0
    assert report["watchdog_timeout_s"] <= report["watchdog_stop_latency_s_median"] < 1.0


def test_pepper_refuses_manual_stiffness_on_its_legs_and_leaves_them_be_for_the_body(endpoint):
    session = qi.Session()
    session.connect(endpoint[1])
    try:
        motion = session.service("ALMotion")
        with pytest.raises(RuntimeError, match="leg joints"):
            motion.setStiffnesses("HipPitch", 1.0)
        with pytest.raises(RuntimeError, match="leg joints"):
            motion.setStiffnesses("Leg", 0.5)
        motion.setStiffnesses("Body", 1.0)  # allowed: the legs stay the robot's to manage
        assert motion.getStiffnesses("HeadYaw") == [1.0]
        motion.setStiffnesses("Body", 0.0)  # every joint it may set is off: the robot rests
        assert motion.robotIsWakeUp() is False
    finally:
        session.close()


def test_arm_protection_answered_with_nothing_is_read_back_and_switched_on_again_at_close(endpoint):
    """NAOqi 2.5's setExternalCollisionProtectionEnabled is void: the adapter reads the outcome back, and a
    protection it left off is on again once it closes, whatever the planner did."""
    session = qi.Session()
    session.connect(endpoint[1])
    motion = session.service("ALMotion")
    try:
        assert motion.setExternalCollisionProtectionEnabled("Arms", True) is None  # void, as on the robot
        robot = NaoqiRobotAdapter(endpoint[1], settings=FAST)
        robot.connect()
        try:
            assert robot.set_arm_protection(False) is True
            assert motion.getExternalCollisionProtectionEnabled("Arms") is False
        finally:
            robot.close()
        assert motion.getExternalCollisionProtectionEnabled("Arms") is True
    finally:
        session.close()


@pytest.mark.parametrize("way_out", ["finished", "stopped", "refused", "link_lost"])
def test_the_reach_switches_the_protection_back_on_whichever_way_it_ends(endpoint, way_out):
    """The arm's moves over the table with the protection off where the owner allows it: on again when the
    swing ends, when the e-stop or a refusal breaks it off, and, when the link was lost in it, first thing
    at the reconnect."""
    from types import SimpleNamespace

    from backend.config import Settings
    from backend.errors import RobotStoppedError
    from backend.planner.phases.common import arm_protection_off

    session = qi.Session()
    session.connect(endpoint[1])
    motion = session.service("ALMotion")
    s = Settings()
    robot = NaoqiRobotAdapter(endpoint[1], settings=FAST)
    robot.connect()
    ctx = SimpleNamespace(
        adapter=robot,
        settings=s.model_copy(update={"robot": s.robot.model_copy(update={"allow_disabling_arm_protection": True})}),
        observe=lambda note: None,
    )
    try:
        with (
            pytest.raises((RobotStoppedError, RobotConnectionError, ValueError))
            if way_out != "finished"
            else (contextlib.nullcontext())
        ):
            with arm_protection_off(ctx):
                assert motion.getExternalCollisionProtectionEnabled("Arms") is False
                if way_out == "stopped":
                    raise RobotStoppedError("the e-stop")
                if way_out == "refused":
                    raise ValueError("the IK refused its input")
                if way_out == "link_lost":
                    robot.abandon_link("the Wi-Fi went")
                    raise RobotConnectionError("the link dropped")
        if way_out == "link_lost":
            assert motion.getExternalCollisionProtectionEnabled("Arms") is False  # nobody could switch it on
            robot.connect()
        assert motion.getExternalCollisionProtectionEnabled("Arms") is True
    finally:
        robot.close()
        motion.setExternalCollisionProtectionEnabled("Arms", True)
        session.close()
