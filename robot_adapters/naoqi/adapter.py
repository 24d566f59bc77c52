"""A real Pepper (NAOqi 2.5 or 2.9) behind the robot-adapter interface, over libqi.

Every NAOqi call is made asynchronously and waited for with a timeout, so a
frozen robot never hangs the caller. A dropped link (the session's
`disconnected` signal, or a call failing for it) is recorded and every later
command fails fast until `connect()` is called again. IK is ours: only joint
angles, base moves and hand commands are sent. Motion that continues on its own
(a base velocity, joints still moving) is watched by a deadman on this side.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any
from urllib.parse import urlparse

import numpy as np

from backend.config import NaoqiSettings, RobotSettings
from backend.errors import (
    RobotAsleepError,
    RobotCommandError,
    RobotConnectionError,
    RobotError,
    RobotReplyError,
    RobotStoppedError,
    RobotTimeoutError,
    RobotTippedError,
)
from backend.geometry.camera import PinholeCamera
from backend.geometry.camera_file import cameras_of
from backend.geometry.transforms import planar_between, planar_compose
from backend.kinematics.cameras import optical_frame
from backend.kinematics.urdf_model import load_urdf
from backend.pepper import CAMERA_HFOV_DEG, CAMERA_VFOV_DEG, HAND_JOINTS, URDF_PATH
from robot_adapters.floor_sensors import FLOOR_KEYS, FloorScan, floor_scan_from_memory
from robot_adapters.interface import (
    BasePose,
    CameraFrame,
    HandCommand,
    Health,
    JointCommand,
    MoveCommand,
    ReflexEvent,
    RobotAdapter,
    RobotState,
    VelocityCommand,
    check_camera,
    check_finite,
    check_speed_cap,
    clamp_base_velocity,
    clamp_fraction,
    clamp_joint_command,
    hand_joint,
)
from robot_adapters.naoqi.frame_timing import RobotClock, StateHistory, StateSample
from robot_adapters.postures import posture
from robot_adapters.qi_runtime import load_qi
from robot_adapters.watchdog import CommandWatchdog

try:
    qi = load_qi()
except ImportError:  # the optional `pepper` extra; the message below says how to get it
    qi = None

CAMERA_INDEX = {"top": 0, "bottom": 1}
RESOLUTION_INDEX = {"qvga": 1, "vga": 2}
K_RGB, K_BGR = 11, 13
# libqi's words for a link that is gone.
LINK_LOST_MARKERS = ("session closed", "socket is not connected", "disconnected", "broken pipe", "reset by peer")
MOVING_RAD_S = 0.02
SUBSCRIBER_NAME = "pepper_grasp"  # NAOqi names our subscriptions pepper_grasp_0, pepper_grasp_1...
FRAME_RETRY_S = 1.0 / 30  # a null image is asked again this soon: within a frame at 15 fps
# After angleInterpolation: the joints count as on their goal within this, checked this often, for at most this.
JOINT_SETTLED_RAD = 0.01
JOINT_STILL_RAD = 1e-3  # per poll: slower than 0.025 rad/s
SETTLE_POLL_S = 0.04  # two ALMotion cycles (50 Hz)
SETTLE_TIMEOUT_S = 0.5
# ALMemory keys of the external-collision reflexes.
MOVE_FAILED_KEY = "ALMotion/MoveFailed"
VELOCITY_CLIPPED_KEY = "ALMotion/Safety/ChainVelocityClipped"
# ALMotion's fall manager raises this ALMemory event when the robot has fallen (NAOqi 2.5 docs, ALMotion
# reflexes: fall manager); Pepper is then down and its motors off until a person stands it up.
FALLEN_KEY = "robotHasFallen"
FALLEN_MESSAGE = "tipped: NAOqi reports the robot has fallen (ALMemory robotHasFallen); stand it up and restart it"
MAX_REFLEX_EVENTS = 256


def parse_reflex_value(key: str, value: Any, time_s: float) -> list[ReflexEvent]:
    """ALMemory's value of a reflex event -> our events (MoveFailed: [cause, status, [x, y, z]];
    ChainVelocityClipped: [[chain, [x, y, z]], ...])."""

    def point(xyz: Any) -> tuple[float, float, float]:
        x, y, z = (float(v) for v in list(xyz)[:3])
        if not all(math.isfinite(v) for v in (x, y, z)):
            raise ValueError("non-finite obstacle position")
        return x, y, z

    if key == MOVE_FAILED_KEY:
        cause, status, where = value[0], int(value[1]), value[2]
        return [ReflexEvent(time_s, "MoveFailed", "Base", str(cause), status, point(where))]
    return [
        ReflexEvent(time_s, "ChainVelocityClipped", str(chain), "clipped", 0, point(where)) for chain, where in value
    ]


def _reply_stamp(reply: Any) -> float | None:
    """An ALImage reply's robot stamp in seconds, None if its fields are not numbers (decoding refuses it)."""
    if not isinstance(reply, (list, tuple)) or len(reply) < 7:
        return None
    seconds, micros = reply[4], reply[5]
    if isinstance(seconds, bool) or not isinstance(seconds, int) or not isinstance(micros, int):
        return None
    return seconds + micros * 1e-6


def require_qi() -> None:
    if qi is None:
        raise RobotConnectionError(
            "the NAOqi adapter needs libqi: pip install -e '.[pepper]' (qi 3.1.5 has wheels for Linux x86_64, "
            "CPython 3.7-3.12 only)"
        )


def explain_connect_error(url: str, message: str) -> str:
    """Turn libqi's connect errors into the likely cause."""
    scheme = urlparse(url).scheme
    low = message.lower()
    if "refused" in low:
        return (
            f"nothing is listening at {url} ({message}). Is the robot on and the address right? "
            "NAOqi 2.5 listens on tcp://IP:9559, NAOqi 2.9 on tcps://IP:9503."
        )
    if "stream truncated" in low or ("ssl" in low and scheme == "tcps"):
        return (
            f"{url} did not speak TLS ({message}): this looks like NAOqi 2.5's plain port; "
            "use tcp://IP:9559 without a password."
        )
    if "disconnected" in low and scheme == "tcp":
        return (
            f"{url} closed the connection ({message}): this looks like NAOqi 2.9's TLS port; "
            "use tcps://IP:9503 with the robot's user and password."
        )
    if "disconnected" in low and scheme == "tcps":
        # libqi drops the robot's "authentication failed" answer and reports only that the link closed.
        return (
            f"{url} closed the connection during login ({message}): the robot likely refused the credentials; "
            "check the robot's user and password (NAOqi 2.9)."
        )
    if "auth" in low or "token" in low or "password" in low:
        return f"{url} refused the credentials ({message}): check the robot's user and password (NAOqi 2.9)."
    return f"could not connect to {url}: {message}"


def decode_image_reply(reply: Any) -> tuple[np.ndarray, float]:
    """ALVideoDevice.getImageRemote's reply -> (RGB image, robot timestamp in s); refuses anything malformed."""
    if not isinstance(reply, (list, tuple)) or len(reply) < 7:
        raise RobotReplyError(f"malformed image reply: expected an ALImage array, got {type(reply).__name__}")
    width, height, layers, space, seconds, micros, data = reply[:7]
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (width, height, layers, space)):
        raise RobotReplyError("malformed image reply: width, height, layers and colour space must be integers")
    if width <= 0 or height <= 0 or layers != 3 or space not in (K_RGB, K_BGR):
        raise RobotReplyError(f"unsupported image: {width}x{height}x{layers}, colour space {space} (want kRGB/kBGR)")
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise RobotReplyError(f"malformed image reply: the pixel buffer is a {type(data).__name__}")
    expected = width * height * layers
    if len(data) != expected:
        raise RobotReplyError(f"malformed image reply: {len(data)} bytes for {width}x{height}x{layers} ({expected})")
    image = np.frombuffer(bytes(data), dtype=np.uint8).reshape(height, width, 3)
    if space == K_BGR:
        image = image[:, :, ::-1]
    return np.ascontiguousarray(image), float(seconds) + float(micros) * 1e-6


class _Authenticator:
    """NAOqi 2.9's client authentication: user and token (the robot's password)."""

    def __init__(self, user: str, token: str) -> None:
        self._data = {"user": user, "token": token}

    def initialAuthData(self) -> dict:  # noqa: N802 - libqi's name
        return dict(self._data)

    def _processAuth(self, data: dict) -> dict:  # noqa: N802 - libqi's name
        return dict(self._data)


class _AuthenticatorFactory:
    def __init__(self, user: str, token: str) -> None:
        self._user, self._token = user, token

    def newAuthenticator(self) -> _Authenticator:  # noqa: N802 - libqi's name
        return _Authenticator(self._user, self._token)


class NaoqiRobotAdapter(RobotAdapter):
    def __init__(
        self,
        url: str,
        password: str | None = None,
        settings: NaoqiSettings | None = None,
        robot: RobotSettings | None = None,
    ) -> None:
        parsed = urlparse(url)
        if parsed.scheme not in ("tcp", "tcps") or parsed.hostname is None:
            raise RobotCommandError(f"robot URL must be tcp://IP:9559 (NAOqi 2.5) or tcps://IP:9503 (2.9), got {url!r}")
        self.url = url
        self._password = password  # kept here only; never logged, never sent anywhere but the robot
        self._settings = settings or NaoqiSettings()
        self._watchdog_timeout_s = (robot or RobotSettings()).watchdog_timeout_s
        # This robot's calibrated cameras, reported with every frame instead of the datasheet's.
        self._calibration = cameras_of((robot or RobotSettings()).camera_file)
        self._model = load_urdf(URDF_PATH)
        self._lock = threading.RLock()
        self._session = None
        self._services: dict[str, Any] = {}
        self._dropped: str | None = None
        self._connected = False
        self._stopped = False
        self._fault: str | None = None
        self._watchdog: CommandWatchdog | None = None
        self._t0 = time.monotonic()
        self._body: list[str] = []
        self._limits: dict[str, tuple[float, float]] = {}
        self._camera = ("top", "qvga")
        self._subscriber: str | None = None
        self._last_joints: tuple[float, dict[str, float]] | None = None
        self._reflex_events: deque[ReflexEvent] = deque(maxlen=MAX_REFLEX_EVENTS)
        self._seen_reflex_values: dict[str, Any] = {}
        self._fallen = False
        # Frames are paired with the state at their capture: polled state, and the robot's image clock.
        self._history = StateHistory()
        self._clock = RobotClock(self._settings.camera_latency_s)
        self._sampler: threading.Thread | None = None
        self._sampler_stop = threading.Event()
        self._last_stamp = -math.inf  # the robot stamp of the last image handed out
        # When the last blocking motion ended (this side's clock): a frame captured before it shows the
        # camera moving, blurred, and at a pose the polled history only approximates.
        self._still_since = -math.inf

    # ---------------------------------------------------------- lifecycle --

    def connect(self) -> None:
        require_qi()
        with self._lock:
            if self._subscriber is not None and self._session is not None and self._dropped is None:
                try:  # reconnecting over a live link: give the old subscription back first
                    self._unsubscribe()
                except RobotError:
                    pass
            self._close_session()
            s = self._settings
            session = qi.Session()
            if urlparse(self.url).scheme == "tcps":
                if self._password is None:
                    raise RobotConnectionError(f"{self.url} is a NAOqi 2.9 (tcps) address: it needs the password")
                session.setClientAuthenticatorFactory(_AuthenticatorFactory(s.user, self._password))
            future = session.connect(self.url, _async=True)
            future.wait(int(s.connect_timeout_s * 1000))
            if not future.isFinished():
                future.cancel()
                raise RobotTimeoutError(
                    f"no answer from {self.url} within {s.connect_timeout_s} s: is it a Pepper, and the port right? "
                    "(NAOqi 2.5: tcp://IP:9559, NAOqi 2.9: tcps://IP:9503)"
                )
            if future.hasError():
                raise RobotConnectionError(explain_connect_error(self.url, future.error()))
            self._session = session
            self._dropped = None
            session.disconnected.connect(self._on_disconnected)
            try:
                for name in ("ALMotion", "ALVideoDevice", "ALRobotPosture", "ALAutonomousLife", "ALMemory"):
                    self._services[name] = session.service(name, _async=True).value(int(s.call_timeout_s * 1000))
            except RuntimeError as error:
                self._close_session()
                raise RobotConnectionError(f"{self.url} does not offer the NAOqi services needed: {error}") from None
            self._drop_leftover_subscriptions()
            # Autonomous Life would move the head and body on its own: switch it off first. That leaves the
            # robot in rest; waking it (it stands up) is the operator's call. Breathing (idle motion) off too.
            self._call("ALAutonomousLife", "setState", "disabled", timeout_s=30.0)  # as long as a rest takes
            self._call("ALMotion", "setBreathEnabled", "Body", False)
            self._seen_reflex_values = {
                key: self._reflex_value(key) for key in (MOVE_FAILED_KEY, VELOCITY_CLIPPED_KEY, FALLEN_KEY)
            }
            self._fallen = False
            self._body = list(self._call("ALMotion", "getBodyNames", "Body"))
            limits = self._call("ALMotion", "getLimits", "Body")
            self._limits = {n: (float(lim[0]), float(lim[1])) for n, lim in zip(self._body, limits, strict=True)}
            self._connected = True
            self._stopped = False
            self._subscriber = None
            if self._watchdog is None:
                self._watchdog = CommandWatchdog(self._watchdog_timeout_s, self._on_watchdog, "naoqi-watchdog")
            self._history.clear()
            self._clock.reset()
            self._sampler_stop.clear()
            if self._sampler is None or not self._sampler.is_alive():
                self._sampler = threading.Thread(target=self._sample_state, name="naoqi-state-sampler", daemon=True)
                self._sampler.start()

    def close(self) -> None:
        with self._lock:
            if self._connected and self._dropped is None:
                try:
                    self._call("ALMotion", "stopMove")
                    self._unsubscribe()
                except (RobotConnectionError, RobotTimeoutError, RobotReplyError, RobotCommandError):
                    pass
            self._connected = False
            self._sampler_stop.set()
            self._close_session()
        if self._watchdog is not None:
            self._watchdog.close()
            self._watchdog = None

    def _close_session(self) -> None:
        if self._session is not None:
            try:
                self._session.close()
            except RuntimeError:
                pass
        self._session = None
        self._services = {}

    def _on_disconnected(self, reason: Any = "") -> None:
        self._dropped = str(reason) or "disconnected"

    # --------------------------------------------------------------- calls --

    def _require_link(self) -> None:
        if self._dropped is not None:
            raise RobotConnectionError(
                f"the link to the robot at {self.url} dropped ({self._dropped}); call connect() to reconnect"
            )
        if self._session is None:
            raise RobotConnectionError(f"not connected to {self.url}; call connect()")

    def _call(self, service: str, method: str, *args: Any, timeout_s: float | None = None, renew: bool = True) -> Any:
        self._require_link()
        timeout = self._settings.call_timeout_s if timeout_s is None else timeout_s
        try:
            future = getattr(self._services[service], method)(*args, _async=True)
            value = future.value(int(timeout * 1000))
        except RuntimeError as error:
            message = str(error)
            if "future timeout" in message.lower():
                future.cancel()
                raise RobotTimeoutError(f"{service}.{method} got no answer within {timeout:.1f} s") from None
            if any(marker in message.lower() for marker in LINK_LOST_MARKERS) or self._dropped is not None:
                self._dropped = self._dropped or message
                raise RobotConnectionError(
                    f"the link to the robot at {self.url} dropped during {service}.{method} ({message}); "
                    "call connect() to reconnect"
                ) from None
            if service == "ALMotion" and self._has_fallen():
                raise RobotTippedError(FALLEN_MESSAGE) from None
            raise RobotCommandError(f"{service}.{method} was refused: {message.splitlines()[0]}") from None
        if renew and self._watchdog is not None:
            self._watchdog.renew()  # only an answered call proves the link and the controller alive
        return value

    def _send(self, service: str, method: str, *args: Any) -> None:
        """Fire and forget (used to stop): queued even if the robot does not answer now."""
        if self._session is None or self._dropped is not None:
            return
        try:
            getattr(self._services[service], method)(*args, _async=True)
        except RuntimeError:
            pass

    def _require_motion_allowed(self) -> None:
        self._require_link()
        if not self._connected:
            raise RobotConnectionError(f"not connected to {self.url}; call connect()")
        if self._stopped:
            raise RobotStoppedError("the robot is stopped; call resume() before moving it")
        if self._has_fallen():
            raise RobotTippedError(FALLEN_MESSAGE)
        if not self._call("ALMotion", "robotIsWakeUp"):
            raise RobotAsleepError("the motors are off; call wake_up() before moving the robot")

    def _busy(self):
        return self._watchdog.busy() if self._watchdog is not None else contextlib.nullcontext()

    @contextlib.contextmanager
    def _moving(self):
        """A blocking motion of the body: the cameras' frames count again only from its end."""
        try:
            with self._busy():
                yield
        finally:
            self._still_since = self._now()

    def _on_watchdog(self) -> None:
        self._send("ALMotion", "stopMove")
        self._send("ALMotion", "killAll")
        self._fault = self._watchdog.last_expiry if self._watchdog else "watchdog stopped motion"

    def _arm(self) -> None:
        self._fault = None
        if self._watchdog is not None:
            self._watchdog.arm()

    # --------------------------------------------------------------- state --

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def _joints(self, renew: bool = True) -> dict[str, float]:
        angles = self._call("ALMotion", "getAngles", "Body", True, renew=renew)
        return dict(zip(self._body, map(float, angles), strict=True))

    def _sample(self, renew: bool = True) -> StateSample:
        """Joints and odometry now, stamped with the middle of the two calls; kept in the history."""
        t0 = self._now()
        joints = self._joints(renew)
        pose = tuple(map(float, self._call("ALMotion", "getRobotPosition", True, renew=renew)))
        sample = StateSample((t0 + self._now()) / 2, joints, pose)
        self._history.add(sample)
        return sample

    def _sample_state(self) -> None:
        """While a camera streams, poll the state for the history frames are paired from. These polls do not
        renew the watchdog: they prove the link, not that the controlling side is alive."""
        period = 1.0 / self._settings.state_sample_hz
        while not self._sampler_stop.wait(period):
            if self._connected and self._subscriber is not None and self._dropped is None:
                try:
                    self._sample(renew=False)
                except (RobotError, KeyError):
                    pass  # the commands report a lost link; the sampler only misses a sample

    def state(self) -> RobotState:
        with self._lock:
            self._require_link()
            joints = self._joints()
            now = self._now()
            pose = self._call("ALMotion", "getRobotPosition", True)
            self._history.add(StateSample(now, joints, tuple(map(float, pose))))  # frames are paired from it too
            moving = False
            if self._last_joints is not None and now > self._last_joints[0]:
                dt = now - self._last_joints[0]
                moving = any(abs(joints[n] - v) / dt > MOVING_RAD_S for n, v in self._last_joints[1].items())
            self._last_joints = (now, joints)
            return RobotState(
                time_s=now,
                joints_rad=joints,
                base_odometry=BasePose(*map(float, pose)),
                hand_opening={"right": joints["RHand"], "left": joints["LHand"]},
                awake=bool(self._call("ALMotion", "robotIsWakeUp")),
                stopped=self._stopped,
                base_moving=bool(self._call("ALMotion", "moveIsActive")),
                joints_moving=moving,
            )

    def joint_limits(self) -> dict[str, tuple[float, float]]:
        self._require_link()
        return dict(self._limits)

    def heartbeat(self) -> Health:
        """Health, never an exception: a robot that does not answer is reported as a fault."""
        try:
            awake = bool(self._call("ALMotion", "robotIsWakeUp"))
            fault = FALLEN_MESSAGE if self._has_fallen() else self._fault
        except (RobotConnectionError, RobotTimeoutError) as error:
            awake, fault = False, str(error)
            if self._watchdog is not None and self._watchdog.last_expiry:
                fault = f"{fault}; {self._watchdog.last_expiry}"
        return Health(self._connected and self._dropped is None, self._now(), awake, self._stopped, fault)

    def wait(self, duration_s: float) -> None:
        check_finite(duration_s=duration_s)
        self._require_link()
        with self._busy():
            time.sleep(max(0.0, duration_s))

    # -------------------------------------------------------------- cameras --

    def _unsubscribe(self) -> None:
        if self._subscriber is not None:
            self._call("ALVideoDevice", "unsubscribe", self._subscriber)
            self._subscriber = None

    def _drop_leftover_subscriptions(self) -> None:
        """Unsubscribe what a client of ours that died left behind: NAOqi keeps at most a few working
        subscriptions per name (`name_0`, `name_1`...), and past them every image is null."""
        for handle in self._call("ALVideoDevice", "getSubscribers"):
            if str(handle).startswith(SUBSCRIBER_NAME + "_") or str(handle) == SUBSCRIBER_NAME:
                self._call("ALVideoDevice", "unsubscribe", str(handle))

    def select_camera(self, camera: str, resolution: str = "qvga") -> None:
        check_camera(camera, resolution)
        with self._lock:
            self._require_link()
            if (camera, resolution) != self._camera or self._subscriber is None:
                self._unsubscribe()
                self._camera = (camera, resolution)
                self._subscriber = self._call(
                    "ALVideoDevice",
                    "subscribeCamera",
                    SUBSCRIBER_NAME,
                    CAMERA_INDEX[camera],
                    RESOLUTION_INDEX[resolution],
                    K_RGB,
                    self._settings.camera_fps,
                )

    def camera_frame(self, timeout_s: float = 2.0) -> CameraFrame:
        check_finite(timeout_s=timeout_s)
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if self._subscriber is None:
                    self.select_camera(*self._camera)
                reply = self._fresh_image(max(deadline - time.monotonic(), 0.05))
                arrived_epoch, arrived = time.time(), self._now()
                image, robot_stamp = decode_image_reply(reply)
                latest = self._sample()  # brackets the capture from after, with the poller's samples before it
            self._clock.observe(arrived_epoch, robot_stamp)
            captured = arrived - (arrived_epoch - self._clock.capture_time(robot_stamp))
            # The newest image is a pipeline's delay old: right after a motion it still shows the camera
            # moving. Wait for one captured after it; the camera delivers one within a few frames.
            if captured >= self._still_since or time.monotonic() + FRAME_RETRY_S > deadline:
                break
        at_capture = self._history.at(captured) or latest  # older than the history: the newest state
        height, width = image.shape[:2]
        camera = PinholeCamera.from_fov(width, height, CAMERA_HFOV_DEG, CAMERA_VFOV_DEG)
        calibrated = self._calibration.get(self._camera[0])
        if calibrated is not None:
            camera = calibrated.scaled_to(width, height)
        return CameraFrame(
            camera=self._camera[0],
            image_rgb=image,
            intrinsics=camera,
            capture_time_s=min(captured, arrived),
            joints_rad=at_capture.joints_rad,
            base_odometry=BasePose(*at_capture.pose),
            T_base_camera=self._model.fk(optical_frame(self._camera[0]), at_capture.joints_rad),
        )

    def _fresh_image(self, timeout_s: float) -> Any:
        """getImageRemote until it answers a new image of the camera asked for: right after subscribing or
        switching, NAOqi answers null, or the other camera's last image, for a frame or two; asked again
        within a frame period, it answers the same image (same stamp) again."""
        deadline = time.monotonic() + timeout_s
        wanted = CAMERA_INDEX[self._camera[0]]
        while True:
            remaining = deadline - time.monotonic()
            reply = self._call("ALVideoDevice", "getImageRemote", self._subscriber, timeout_s=max(remaining, 0.05))
            if reply is not None and (len(reply) < 8 or reply[7] == wanted):
                stamp = _reply_stamp(reply)
                if stamp is None or stamp > self._last_stamp:
                    self._last_stamp = stamp if stamp is not None else self._last_stamp
                    return reply
            if time.monotonic() + FRAME_RETRY_S > deadline:
                if reply is None:
                    what = "no image"
                elif len(reply) >= 8 and reply[7] != wanted:
                    what = f"images of camera {reply[7]} only"
                else:
                    what = "no new image"
                raise RobotReplyError(f"the {self._camera[0]} camera gave {what} within {timeout_s:.1f} s")
            time.sleep(FRAME_RETRY_S)

    # ----------------------------------------------------------------- base --

    def move_to(
        self, x_m: float, y_m: float, theta_rad: float, timeout_s: float = 30.0, speed_mps: float | None = None
    ) -> MoveCommand:
        """Sent as moveTo segments of bounded length: a lost client leaves at most one running.

        Each moveTo is relative to where *that* call starts, so N calls of the goal / N would drive an arc
        (0.16 m off for 0.8 m at 0.8 rad). Each segment is instead the move from the pose the robot has
        now (its odometry) to the next waypoint along the straight way to the goal, so segments never add
        up their errors and the last one ends on the goal."""
        check_finite(x_m=x_m, y_m=y_m, theta_rad=theta_rad, timeout_s=timeout_s)
        cap = check_speed_cap(speed_mps)
        config = [] if cap is None else [[["MaxVelXY", cap]]]
        s = self._settings
        with self._moving():
            self._require_motion_allowed()
            t0 = time.monotonic()
            start = self._call("ALMotion", "getRobotPosition", True)
            pieces = max(
                1, math.ceil(max(math.hypot(x_m, y_m) / s.move_segment_m, abs(theta_rad) / s.move_segment_rad))
            )
            completed, timed_out = True, False
            for piece in range(1, pieces + 1):
                fraction = piece / pieces
                waypoint = planar_compose(tuple(start), (x_m * fraction, y_m * fraction, theta_rad * fraction))
                if self._stopped:
                    completed = False
                    break
                remaining = timeout_s - (time.monotonic() - t0)
                if remaining <= 0:
                    completed, timed_out = False, True
                    break
                here = tuple(self._call("ALMotion", "getRobotPosition", True)) if piece > 1 else tuple(start)
                try:
                    ok = self._call("ALMotion", "moveTo", *planar_between(here, waypoint), *config, timeout_s=remaining)
                except RobotTimeoutError:
                    self._send("ALMotion", "stopMove")
                    completed, timed_out = False, True
                    break
                if not ok:
                    completed = False
                    break
            end = self._call("ALMotion", "getRobotPosition", True)
            if not completed:
                self._collect_reflexes()
        achieved = BasePose(*planar_between(tuple(start), tuple(end)))
        return MoveCommand(
            x_m=float(x_m),
            y_m=float(y_m),
            theta_rad=float(theta_rad),
            completed=completed,
            interrupted=self._stopped,
            blocked_by_obstacle=not completed and not self._stopped and not timed_out,
            timed_out=timed_out,
            achieved=achieved,
            duration_s=time.monotonic() - t0,
        )

    def move_toward(self, vx_mps: float, vy_mps: float, wz_rad_s: float) -> VelocityCommand:
        command = clamp_base_velocity(vx_mps, vy_mps, wz_rad_s)
        with self._lock:
            self._require_motion_allowed()
            self._call("ALMotion", "move", command.vx_mps, command.vy_mps, command.wz_rad_s)
            if command.vx_mps or command.vy_mps or command.wz_rad_s:
                self._arm()
        return command

    # ---------------------------------------------------------------- joints --

    def set_angles(self, names: Sequence[str], angles_rad: Sequence[float], fraction_max_speed: float) -> JointCommand:
        fraction = clamp_fraction(fraction_max_speed)
        self._require_link()
        names, sent, clamped = clamp_joint_command(names, angles_rad, self._limits)
        with self._lock:
            self._require_motion_allowed()
            self._call("ALMotion", "setAngles", list(names), list(sent), fraction)
            self._arm()
        return JointCommand(names, sent, clamped, fraction_max_speed=fraction)

    def interpolate_angles(
        self, names: Sequence[str], angles_rad: Sequence[float], duration_s: float, timeout_s: float | None = None
    ) -> JointCommand:
        check_finite(duration_s=duration_s)
        self._require_link()
        names, sent, clamped = clamp_joint_command(names, angles_rad, self._limits)
        duration = max(duration_s, 0.05)
        # Near furniture the arm protection slows the trajectory itself, and the call returns that much later.
        slowest = duration * self._settings.clipped_motion_slowdown
        limit = timeout_s if timeout_s is not None else slowest + self._settings.call_timeout_s + 2.0
        with self._moving():
            self._require_motion_allowed()
            try:
                self._call(
                    "ALMotion",
                    "angleInterpolation",
                    list(names),
                    list(sent),
                    [duration] * len(names),
                    True,
                    timeout_s=limit,
                )
                # angleInterpolation returns when its trajectory ends; the arm lags behind it (and sags).
                completed = not self._stopped and self._settle(names, sent)
            except RobotTimeoutError:
                self._send("ALMotion", "killAll")
                completed = False
        return JointCommand(names, sent, clamped, duration_s=duration, completed=completed)

    def _settle(self, names: Sequence[str], goal: Sequence[float]) -> bool:
        """Wait (at most SETTLE_TIMEOUT_S) for the measured joints to reach the goal; False if they stopped
        short (something in the way) or were still on their way."""
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        previous: list[float] | None = None
        while True:
            measured = [float(v) for v in self._call("ALMotion", "getAngles", list(names), True)]
            errors = [abs(m - g) for m, g in zip(measured, goal, strict=True)]
            change = math.inf if previous is None else max(abs(a - b) for a, b in zip(measured, previous, strict=True))
            # On the goal, and still: a joint creeping the last few mrad in still moves a camera on the head.
            if max(errors, default=0.0) <= JOINT_SETTLED_RAD and change < JOINT_STILL_RAD:
                return True
            stalled = change < JOINT_STILL_RAD
            if stalled or time.monotonic() >= deadline or self._stopped:
                return max(errors, default=0.0) <= JOINT_SETTLED_RAD
            previous = measured
            time.sleep(SETTLE_POLL_S)

    def go_to_posture(self, name: str, fraction_max_speed: float = 0.5) -> JointCommand:
        fraction = clamp_fraction(fraction_max_speed)
        goals = posture(name)
        with self._moving():
            self._require_motion_allowed()
            ok = self._call("ALRobotPosture", "goToPosture", name, fraction, timeout_s=30.0)
        names = tuple(goals)
        return JointCommand(
            names, tuple(goals.values()), (), fraction_max_speed=fraction, completed=bool(ok) and not self._stopped
        )

    # ----------------------------------------------------------------- hands --

    def _hand(self, side: str, method: str, timeout_s: float) -> HandCommand:
        joint = hand_joint(side)
        check_finite(timeout_s=timeout_s)
        with self._busy():
            self._require_motion_allowed()
            try:
                self._call("ALMotion", method, joint, timeout_s=timeout_s)
                completed = not self._stopped
            except RobotTimeoutError:
                completed = False
            opening = float(self._call("ALMotion", "getAngles", joint, True)[0])
        return HandCommand(side, 0.98 if method == "openHand" else 0.02, opening, completed)

    def open_hand(self, side: str, timeout_s: float = 3.0) -> HandCommand:
        return self._hand(side, "openHand", timeout_s)

    def close_hand(self, side: str, timeout_s: float = 3.0) -> HandCommand:
        return self._hand(side, "closeHand", timeout_s)

    # -------------------------------------------------------- floor sensors --

    def floor_scan(self) -> FloorScan:
        """The lasers' and sonars' ALMemory values, read in one getListData."""
        values = self._call("ALMemory", "getListData", list(FLOOR_KEYS))
        now = self._now()
        try:
            return floor_scan_from_memory(now, list(values))
        except (TypeError, ValueError) as error:
            raise RobotReplyError(f"malformed floor sensor values: {error}") from None

    # ------------------------------------------------------------- reflexes --

    def _reflex_value(self, key: str) -> Any:
        try:
            return self._call("ALMemory", "getData", key)
        except RobotCommandError:  # never raised since boot: ALMemory has no such key yet
            return None

    def _has_fallen(self) -> bool:
        """Has the fall manager raised its event since we connected? Latched until a new connection. (ALMemory
        keeps an event's last value: a fall before we connected is the baseline, not a new one.)"""
        if not self._fallen:
            value = self._reflex_value(FALLEN_KEY)
            self._fallen = bool(value) and value != self._seen_reflex_values.get(FALLEN_KEY)
        return self._fallen

    def _collect_reflexes(self) -> None:
        """Read the reflexes' ALMemory events; a value that changed since the last read is a new firing."""
        now = self._now()
        for key in (MOVE_FAILED_KEY, VELOCITY_CLIPPED_KEY):
            value = self._reflex_value(key)
            if value is None or value == self._seen_reflex_values.get(key):
                continue
            self._seen_reflex_values[key] = value
            try:
                self._reflex_events.extend(parse_reflex_value(key, value, now))
            except (TypeError, ValueError, IndexError):
                raise RobotReplyError(f"malformed {key} event: {value!r:.200}") from None

    def reflex_events(self) -> list[ReflexEvent]:
        with self._lock:
            self._collect_reflexes()
            events = list(self._reflex_events)
            self._reflex_events.clear()
            return events

    def set_arm_protection(self, enabled: bool) -> bool:
        """NAOqi 2.5 allows it (for a client the robot's owner trusts); 2.9 through its gateway does not."""
        try:
            return bool(self._call("ALMotion", "setExternalCollisionProtectionEnabled", "Arms", bool(enabled)))
        except RobotCommandError:
            return False

    # ---------------------------------------------------------------- safety --

    def stop(self) -> None:
        """stopMove + killAll, then hold where the joints are; latched until resume(). The hands are left
        out of the hold: held where it is, a hand squeezing a bottle stops squeezing and drops it."""
        self._stopped = True
        self._send("ALMotion", "stopMove")
        self._send("ALMotion", "killAll")
        try:
            joints = {n: v for n, v in self._joints().items() if n not in HAND_JOINTS}
            self._send("ALMotion", "setAngles", list(joints), list(joints.values()), 0.2)
        except (RobotConnectionError, RobotTimeoutError, RobotCommandError):
            pass  # the stop itself is already queued

    def resume(self) -> None:
        self._require_link()
        self._stopped = False

    def wake_up(self) -> None:
        self._call("ALMotion", "wakeUp", timeout_s=30.0)

    def rest(self) -> None:
        self._call("ALMotion", "rest", timeout_s=30.0)
