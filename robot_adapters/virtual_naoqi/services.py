"""NAOqi services (ALMotion, ALVideoDevice, ALRobotPosture, ALAutonomousLife, ALMemory) backed by the
simulated Pepper.

Method names, argument order and return layouts are NAOqi 2.5's. libqi does not
enforce the declared types of a Python service, so every method checks its
arguments the way the robot would refuse them, and raises with a message that
names the method and the problem (it reaches the client as the call's error).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from backend.errors import NaoqiCallError, PepperGraspError
from backend.geometry.transforms import invert, matrix_to_rpy
from backend.kinematics.urdf_model import load_urdf
from backend.pepper import CAMERAS, LEG_JOINTS, URDF_PATH
from robot_adapters.floor_sensors import FLOOR_KEYS
from robot_adapters.interface import MAX_BASE_SPEED_MPS, MAX_BASE_YAW_RATE_RAD_S, ReflexEvent, RobotAdapter
from robot_adapters.postures import POSTURES
from robot_adapters.qi_runtime import load_qi

qi = load_qi()

CHAINS = {
    "Head": ("HeadYaw", "HeadPitch"),
    "LArm": ("LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw", "LHand"),
    "RArm": ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw", "RHand"),
    "Leg": ("HipRoll", "HipPitch", "KneePitch"),
}
BODY = tuple(j for chain in ("Head", "LArm", "RArm", "Leg") for j in CHAINS[chain])
FRAME_TORSO, FRAME_WORLD, FRAME_ROBOT = 0, 1, 2
# getPosition names -> frames of our URDF (NAOqi's camera frames are x forward, like ours).
POSITION_FRAMES = {
    "Torso": "torso",
    "Head": "Head",
    "CameraTop": "CameraTop_frame",
    "CameraBottom": "CameraBottom_frame",
    "RArm": "r_wrist",
    "LArm": "l_wrist",
    "RHand": "r_hand",
    "LHand": "l_hand",
}
# NAOqi's camera indices (kTopCamera 0, kBottomCamera 1); 2 (depth) and 3 (stereo) do not exist on this Pepper.
CAMERA_BY_INDEX = dict(enumerate(CAMERAS))
RESOLUTIONS = {1: "qvga", 2: "vga"}
COLOR_SPACES = {11: "RGB", 13: "BGR"}
IMAGE_SIGNATURE = "(iiiiiiriffff)"  # ALImage: w, h, layers, colorspace, s, us, data, camera, 4 angles
# getImageRemote answers an ALImage or null ("+": optional keeps the buffer a buffer, where a dynamic value
# would turn it into its repr text).
OPTIONAL_IMAGE_SIGNATURE = "+" + IMAGE_SIGNATURE
HAND_NAMES = {"RHand": "right", "LHand": "left"}
# moveTo's move configuration (ALMotion "Move config"): Pepper's bounds for the planar speed cap.
MAX_VEL_XY_BOUNDS_MPS = (0.1, 0.55)
MOVE_FAILED_KEY = "ALMotion/MoveFailed"
FALLEN_KEY = "robotHasFallen"
VELOCITY_CLIPPED_KEY = "ALMotion/Safety/ChainVelocityClipped"
BREATH_CHAINS = ("Body", "Legs", "Arms", "LArm", "RArm", "Head")
NaoqiVersion = str  # "2.5" (tcp) or "2.9" (tcps, behind the gateway)


def _string(method: str, what: str, value: Any) -> str:
    if not isinstance(value, str):
        raise NaoqiCallError(f"{method}: {what} must be a string, got {type(value).__name__}")
    return value


def _number(method: str, what: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise NaoqiCallError(f"{method}: {what} must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise NaoqiCallError(f"{method}: {what} must be finite, got {value}")
    return float(value)


def _integer(method: str, what: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise NaoqiCallError(f"{method}: {what} must be an integer, got {type(value).__name__}")
    return value


def _names(method: str, value: Any) -> list[str]:
    """A joint name, a chain name, "Body", or a list of joint names."""
    if isinstance(value, str):
        if value == "Body":
            return list(BODY)
        if value in CHAINS:
            return list(CHAINS[value])
        value = [value]
    if not isinstance(value, (list, tuple)) or not value:
        raise NaoqiCallError(f"{method}: names must be a joint or chain name or a non-empty list of joint names")
    for name in value:
        if not isinstance(name, str) or name not in BODY:
            raise NaoqiCallError(f"{method}: unknown joint {name!r}")
    return list(value)


def _values(method: str, what: str, value: Any, count: int) -> list[float]:
    values = [value] * count if isinstance(value, (int, float)) and not isinstance(value, bool) else value
    if not isinstance(values, (list, tuple)) or len(values) != count:
        raise NaoqiCallError(f"{method}: {what} must be a number or a list of {count} numbers")
    return [_number(method, what, v) for v in values]


def _fraction(method: str, value: Any) -> float:
    fraction = _number(method, "fractionMaxSpeed", value)
    if not 0.0 < fraction <= 1.0:
        raise NaoqiCallError(f"{method}: fractionMaxSpeed must be in (0, 1], got {fraction}")
    return fraction


def _guard(method: str, call):
    """Run an adapter call; the adapter's own errors become the NAOqi call's error."""
    try:
        return call()
    except PepperGraspError as error:
        raise NaoqiCallError(f"{method}: {error}") from None


@qi.multiThreaded()
class ALMotion:
    """Joints, hands, base and stiffness. Multi-threaded: stopMove must not wait behind a moveTo."""

    def __init__(self, robot: RobotAdapter, version: NaoqiVersion = "2.5") -> None:
        self._robot = robot
        self._version = version
        self._model = load_urdf(URDF_PATH)
        self._collision_protection = {"Arms": True, "Move": True, "All": True}
        self._stiffness = dict.fromkeys(BODY, 1.0)
        self._breathing = dict.fromkeys(BREATH_CHAINS, True)  # Autonomous Life's idle motion, on at boot

    # -- stiffness --

    @qi.bind(qi.Void, ())
    def wakeUp(self) -> None:
        """Motors on; a resting robot stands up to StandInit (the simulated Pepper's wake_up does it)."""
        _guard("ALMotion.wakeUp", self._robot.wake_up)
        self._stiffness = dict.fromkeys(BODY, 1.0)

    @qi.bind(qi.Void, ())
    def rest(self) -> None:
        _guard("ALMotion.rest", self._robot.rest)
        self._stiffness = dict.fromkeys(BODY, 0.0)

    @qi.bind(qi.Bool, ())
    def robotIsWakeUp(self) -> bool:
        return self._robot.state().awake

    @qi.bind(qi.Void, (qi.Dynamic, qi.Dynamic))
    def setStiffnesses(self, names: Any, stiffnesses: Any) -> None:
        """Pepper manages its legs' stiffness itself: naming a leg joint is refused; "Body" leaves them be."""
        method = "ALMotion.setStiffnesses"
        joints = _names(method, names)
        values = _values(method, "stiffnesses", stiffnesses, len(joints))
        if names != "Body" and any(j in LEG_JOINTS for j in joints):
            raise NaoqiCallError(f"{method}: the leg joints' stiffness cannot be set on Pepper")
        kept = [(j, v) for j, v in zip(joints, values, strict=True) if j not in LEG_JOINTS]
        joints, values = [j for j, _ in kept], [v for _, v in kept]
        if any(not 0.0 <= v <= 1.0 for v in values):
            raise NaoqiCallError("ALMotion.setStiffnesses: stiffnesses must be within [0, 1]")
        self._stiffness.update(zip(joints, values, strict=True))
        if all(v == 0.0 for n, v in self._stiffness.items() if n not in LEG_JOINTS):  # legs: the robot's
            _guard("ALMotion.setStiffnesses", self._robot.rest)
        elif not self._robot.state().awake and any(values):
            motors_on = getattr(self._robot, "motors_on", self._robot.wake_up)  # the simulator's: no posture
            motors_on()

    @qi.bind(qi.List(qi.Float), (qi.Dynamic,))
    def getStiffnesses(self, names: Any) -> list[float]:
        return [self._stiffness[n] for n in _names("ALMotion.getStiffnesses", names)]

    # -- joints --

    @qi.bind(qi.Void, (qi.Dynamic, qi.Dynamic, qi.Float))
    def setAngles(self, names: Any, angles: Any, fractionMaxSpeed: Any) -> None:
        joints = _names("ALMotion.setAngles", names)
        values = _values("ALMotion.setAngles", "angles", angles, len(joints))
        fraction = _fraction("ALMotion.setAngles", fractionMaxSpeed)
        _guard("ALMotion.setAngles", lambda: self._robot.set_angles(joints, values, fraction))

    @qi.bind(qi.Void, (qi.Dynamic, qi.Dynamic, qi.Float))
    def angleInterpolationWithSpeed(self, names: Any, targetAngles: Any, maxSpeedFraction: Any) -> None:
        method = "ALMotion.angleInterpolationWithSpeed"
        joints = _names(method, names)
        values = _values(method, "targetAngles", targetAngles, len(joints))
        fraction = _fraction(method, maxSpeedFraction)
        state = self._robot.state()
        speeds = {n: self._model.joint(n).velocity for n in joints}
        duration = max(
            abs(v - state.joints_rad[n]) / (speeds[n] * fraction) for n, v in zip(joints, values, strict=True)
        )
        # Like NAOqi's, it returns when the trajectory ends, not when the joints have settled.
        _guard(method, lambda: self._robot.interpolate_angles(joints, values, duration, settle=False))

    @qi.bind(qi.Void, (qi.Dynamic, qi.Dynamic, qi.Dynamic, qi.Bool))
    def angleInterpolation(self, names: Any, angleLists: Any, timeLists: Any, isAbsolute: Any) -> None:
        """Keyframes shared by all joints: angleLists[j][k] reached at timeLists[j][k] seconds."""
        method = "ALMotion.angleInterpolation"
        joints = _names(method, names)
        if len(joints) == 1 and not isinstance(angleLists, (list, tuple)):
            angleLists, timeLists = [[angleLists]], [[timeLists] if not isinstance(timeLists, list) else timeLists]
        if not isinstance(angleLists, (list, tuple)) or len(angleLists) != len(joints):
            raise NaoqiCallError(f"{method}: angleLists must hold one entry per joint")
        keyframes = [a if isinstance(a, (list, tuple)) else [a] for a in angleLists]
        times = timeLists if isinstance(timeLists, (list, tuple)) else [timeLists]
        times = [t if isinstance(t, (list, tuple)) else [t] for t in times]
        if len(times) == 1 and len(joints) > 1:
            times = times * len(joints)
        if (
            len(times) != len(joints)
            or any(len(t) != len(times[0]) for t in times)
            or any(len(k) != len(times[0]) for k in keyframes)
        ):
            raise NaoqiCallError(f"{method}: every joint needs as many angles as times, and the same times")
        moments = [_number(method, "time", t) for t in times[0]]
        if any(b <= a for a, b in zip([0.0, *moments], moments, strict=False)):
            raise NaoqiCallError(f"{method}: times must be positive and increasing")
        start = self._robot.state().joints_rad if not isinstance(isAbsolute, bool) or not isAbsolute else None
        previous = 0.0
        for k, moment in enumerate(moments):
            values = [_number(method, "angle", keyframes[j][k]) for j in range(len(joints))]
            if start is not None:
                values = [start[n] + v for n, v in zip(joints, values, strict=True)]
            _guard(
                method,
                lambda v=values, d=moment - previous: self._robot.interpolate_angles(joints, v, d, settle=False),
            )
            previous = moment

    @qi.bind(qi.List(qi.Float), (qi.Dynamic, qi.Bool))
    def getAngles(self, names: Any, useSensors: Any) -> list[float]:
        """The sensors' angles, or with useSensors false the commanded ones (which a lagging arm is behind)."""
        joints = _names("ALMotion.getAngles", names)
        angles = self._robot.state().joints_rad if useSensors else self._commanded()
        return [float(angles[n]) for n in joints]

    def _commanded(self) -> dict[str, float]:
        measured = self._robot.state().joints_rad
        commanded = getattr(self._robot, "commanded_angles", None)  # the simulator's; other robots: measured
        return {**measured, **commanded()} if commanded is not None else measured

    @qi.bind(qi.List(qi.String), (qi.String,))
    def getBodyNames(self, name: Any) -> list[str]:
        return _names("ALMotion.getBodyNames", _string("ALMotion.getBodyNames", "name", name))

    @qi.bind(qi.List(qi.List(qi.Float)), (qi.Dynamic,))
    def getLimits(self, name: Any) -> list[list[float]]:
        limits = self._robot.joint_limits()
        out = []
        for joint in _names("ALMotion.getLimits", name):
            spec = self._model.joint(joint)
            out.append([limits[joint][0], limits[joint][1], spec.velocity, spec.effort])
        return out

    # -- hands --

    def _hand(self, method: str, handName: Any) -> str:
        name = _string(method, "handName", handName)
        if name not in HAND_NAMES:
            raise NaoqiCallError(f"{method}: handName must be RHand or LHand, got {name!r}")
        return HAND_NAMES[name]

    @qi.bind(qi.Void, (qi.String,))
    def openHand(self, handName: Any) -> None:
        side = self._hand("ALMotion.openHand", handName)
        _guard("ALMotion.openHand", lambda: self._robot.open_hand(side))

    @qi.bind(qi.Void, (qi.String,))
    def closeHand(self, handName: Any) -> None:
        side = self._hand("ALMotion.closeHand", handName)
        _guard("ALMotion.closeHand", lambda: self._robot.close_hand(side))

    # -- base --

    @qi.bind(qi.Bool, (qi.Float, qi.Float, qi.Float))
    def moveTo(self, x: Any, y: Any, theta: Any) -> bool:
        """Blocking, in FRAME_ROBOT; False when the move was interrupted or refused (ALMotion/MoveFailed)."""
        return self._move_to("ALMotion.moveTo", x, y, theta, None)

    @qi.bind(qi.Bool, (qi.Float, qi.Float, qi.Float, qi.Dynamic), methodName="moveTo")
    def moveToWithConfig(self, x: Any, y: Any, theta: Any, moveConfig: Any) -> bool:
        """moveTo with a move configuration: [["MaxVelXY", m/s], ...]; other keys are accepted and ignored."""
        method = "ALMotion.moveTo"
        speed = None
        if not isinstance(moveConfig, (list, tuple)):
            raise NaoqiCallError(f"{method}: moveConfig must be a list of [name, value] pairs")
        for pair in moveConfig:
            if not isinstance(pair, (list, tuple)) or len(pair) != 2 or not isinstance(pair[0], str):
                raise NaoqiCallError(f"{method}: moveConfig must be a list of [name, value] pairs")
            if pair[0] == "MaxVelXY":
                low, high = MAX_VEL_XY_BOUNDS_MPS
                speed = min(max(_number(method, "MaxVelXY", pair[1]), low), high)
        return self._move_to(method, x, y, theta, speed)

    def _move_to(self, method: str, x: Any, y: Any, theta: Any, speed_mps: float | None) -> bool:
        args = [_number(method, n, v) for n, v in (("x", x), ("y", y), ("theta", theta))]
        distance = math.hypot(args[0], args[1])
        timeout = 10.0 + distance / 0.1 + abs(args[2]) / 0.2
        result = _guard(method, lambda: self._robot.move_to(*args, timeout_s=timeout, speed_mps=speed_mps))
        return bool(result.completed)

    @qi.bind(qi.Void, (qi.Float, qi.Float, qi.Float))
    def move(self, x: Any, y: Any, theta: Any) -> None:
        """Velocity in FRAME_ROBOT (m/s, rad/s) until told otherwise."""
        method = "ALMotion.move"
        args = [_number(method, n, v) for n, v in (("x", x), ("y", y), ("theta", theta))]
        _guard(method, lambda: self._robot.move_toward(*args))

    @qi.bind(qi.Void, (qi.Float, qi.Float, qi.Float))
    def moveToward(self, x: Any, y: Any, theta: Any) -> None:
        """Normalised velocity: each component a fraction of the top speed, in [-1, 1]."""
        method = "ALMotion.moveToward"
        args = [_number(method, n, v) for n, v in (("x", x), ("y", y), ("theta", theta))]
        if any(abs(a) > 1.0 for a in args):
            raise NaoqiCallError(f"{method}: normalised velocities must be within [-1, 1]")
        vx, vy, wz = args[0] * MAX_BASE_SPEED_MPS, args[1] * MAX_BASE_SPEED_MPS, args[2] * MAX_BASE_YAW_RATE_RAD_S
        _guard(method, lambda: self._robot.move_toward(vx, vy, wz))

    @qi.bind(qi.Void, ())
    def stopMove(self) -> None:
        self._robot.halt_base()

    @qi.bind(qi.Void, ())
    def killAll(self) -> None:
        self._robot.halt_joints()
        self._robot.halt_base()

    @qi.bind(qi.Bool, ())
    def moveIsActive(self) -> bool:
        return self._robot.state().base_moving

    @qi.bind(qi.List(qi.Float), (qi.Bool,))
    def getRobotPosition(self, useSensors: Any) -> list[float]:
        pose = self._robot.state().base_odometry
        return [pose.x_m, pose.y_m, pose.theta_rad]

    @qi.bind(qi.List(qi.Float), (qi.String, qi.Int32, qi.Bool))
    def getPosition(self, name: Any, space: Any, useSensors: Any) -> list[float]:
        """[x, y, z, wx, wy, wz] of a body part in FRAME_TORSO (0), FRAME_WORLD (1) or FRAME_ROBOT (2)."""
        method = "ALMotion.getPosition"
        part = _string(method, "name", name)
        if part not in POSITION_FRAMES:
            raise NaoqiCallError(f"{method}: unknown name {part!r}; use one of {', '.join(POSITION_FRAMES)}")
        frame_space = _integer(method, "space", space)
        if frame_space not in (FRAME_TORSO, FRAME_WORLD, FRAME_ROBOT):
            raise NaoqiCallError(f"{method}: space must be 0 (torso), 1 (world) or 2 (robot), got {frame_space}")
        state = self._robot.state()
        T = self._model.fk(POSITION_FRAMES[part], state.joints_rad)
        if frame_space == FRAME_TORSO:
            T = invert(self._model.fk("torso", state.joints_rad)) @ T
        elif frame_space == FRAME_WORLD:
            pose = state.base_odometry
            c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
            T_world_robot = np.array([[c, -s, 0, pose.x_m], [s, c, 0, pose.y_m], [0, 0, 1, 0], [0, 0, 0, 1.0]])
            T = T_world_robot @ T
        return [*map(float, T[:3, 3]), *matrix_to_rpy(T[:3, :3])]

    @qi.bind(qi.Bool, (qi.String, qi.Bool))
    def setExternalCollisionProtectionEnabled(self, name: Any, enable: Any) -> bool:
        """NAOqi 2.5 lets a client switch the arms' protection off; on 2.9 the call is not reachable (field
        report: the reference thesis' robot). The base's protection stays on in this model either way."""
        method = "ALMotion.setExternalCollisionProtectionEnabled"
        part = _string(method, "name", name)
        if self._version != "2.5":
            raise NaoqiCallError(f"{method}: not reachable on this robot (NAOqi {self._version})")
        if part not in self._collision_protection:
            raise NaoqiCallError(f"{method}: name must be Arms, Move or All")
        if part == "Arms" and _guard(method, lambda: self._robot.set_arm_protection(bool(enable))):
            self._collision_protection["Arms"] = bool(enable)
        return self._collision_protection[part] == bool(enable)

    @qi.bind(qi.Void, (qi.String, qi.Bool))
    def setBreathEnabled(self, pChain: Any, pIsEnabled: Any) -> None:
        chain = _string("ALMotion.setBreathEnabled", "pChain", pChain)
        if chain not in BREATH_CHAINS:
            raise NaoqiCallError(f"ALMotion.setBreathEnabled: unknown chain {chain!r}; use {', '.join(BREATH_CHAINS)}")
        chains = BREATH_CHAINS if chain == "Body" else (chain,)
        for name in chains:
            self._breathing[name] = bool(pIsEnabled)

    @qi.bind(qi.Bool, (qi.String,))
    def getBreathEnabled(self, pChain: Any) -> bool:
        chain = _string("ALMotion.getBreathEnabled", "pChain", pChain)
        if chain not in BREATH_CHAINS:
            raise NaoqiCallError(f"ALMotion.getBreathEnabled: unknown chain {chain!r}")
        return self._breathing[chain]

    @qi.bind(qi.Bool, (qi.String,))
    def getExternalCollisionProtectionEnabled(self, name: Any) -> bool:
        return self._collision_protection.get(_string("ALMotion.getExternalCollision", "name", name), True)


@qi.multiThreaded()
class ALVideoDevice:
    """Subscriptions and images, as NAOqi's ALVideoDevice gives them.

    Like the robot's, one camera streams at a time into a buffer at its frame rate, and getImageRemote
    hands out the newest image at once, or null while there is none: right after subscribing, and after
    asking for the other camera, until the stream has switched. Subscriptions are named `name_0`,
    `name_1`... (the lowest free index); a name has at most `MAX_SUBSCRIBERS_PER_NAME` working ones, and
    images for the subscriptions beyond come back null. A client that dies leaves its subscriptions
    behind (getSubscribers lists them). Sources: NAOqi's ALVideoDevice documentation (subscribeCamera,
    getImageRemote, getSubscribers) and the field reports gathered in the project's facts sheet.

    Each image carries the robot's clock at its capture (ALImage's seconds and microseconds) and is handed
    out only `latency_s` later: the camera pipeline's delay, so the newest image is always a little old.
    """

    MAX_SUBSCRIBERS_PER_NAME = 6

    def __init__(self, robot: RobotAdapter, latency_s: float = 0.0) -> None:
        self._robot = robot
        self._latency_s = latency_s
        self._subscribers: dict[str, tuple[str, str, int]] = {}  # handle -> camera, resolution, colour space
        self._lock = threading.Condition()
        self._stream: tuple[str, str] | None = None  # what the capture thread records
        self._recent: deque[tuple[tuple[str, str], Any, float]] = deque(maxlen=8)  # (stream, frame, stamp)
        self._closed = False
        self._thread = threading.Thread(target=self._capture_loop, name="virtual-camera", daemon=True)
        self._thread.start()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._lock.notify_all()

    def _capture_loop(self) -> None:
        while True:
            with self._lock:
                while self._stream is None and not self._closed:
                    self._lock.wait()
                if self._closed:
                    return
                stream = self._stream
            try:
                self._robot.select_camera(*stream)
                frame = self._robot.camera_frame()  # paced by the camera's frame rate
            except PepperGraspError:
                time.sleep(0.1)
                continue
            # The robot's clock at the exposure, as ALImage stamps it: not when the render was done.
            stamp = getattr(self._robot, "last_capture_epoch_s", None) or time.time()
            with self._lock:
                self._recent.append((stream, frame, stamp))
                self._lock.notify_all()

    def _deliverable(self, wanted: tuple[str, str]) -> tuple[Any, float] | None:
        """The newest image of this stream that has come through the pipeline by now."""
        now = time.time()
        for stream, frame, stamp in reversed(self._recent):
            if stream == wanted and stamp <= now - self._latency_s:
                return frame, stamp
        return None

    @qi.bind(qi.String, (qi.String, qi.Int32, qi.Int32, qi.Int32, qi.Int32))
    def subscribeCamera(self, name: Any, cameraIndex: Any, resolution: Any, colorSpace: Any, fps: Any) -> str:
        method = "ALVideoDevice.subscribeCamera"
        base = _string(method, "name", name)
        camera = _integer(method, "cameraIndex", cameraIndex)
        res = _integer(method, "resolution", resolution)
        space = _integer(method, "colorSpace", colorSpace)
        rate = _integer(method, "fps", fps)
        if camera not in CAMERA_BY_INDEX:
            raise NaoqiCallError(f"{method}: camera {camera} does not exist here; use 0 (top) or 1 (bottom)")
        if res not in RESOLUTIONS:
            raise NaoqiCallError(f"{method}: resolution {res} is not served; use 1 (kQVGA) or 2 (kVGA)")
        if space not in COLOR_SPACES:
            raise NaoqiCallError(f"{method}: colour space {space} is not served; use 11 (kRGB) or 13 (kBGR)")
        if not 1 <= rate <= 30:
            raise NaoqiCallError(f"{method}: fps must be within 1..30, got {rate}")
        with self._lock:
            n = 0
            while f"{base}_{n}" in self._subscribers:  # NAOqi names each subscription name_N, lowest N free
                n += 1
            handle = f"{base}_{n}"
            self._subscribers[handle] = (CAMERA_BY_INDEX[camera], RESOLUTIONS[res], space)
        return handle

    @qi.bind(qi.Bool, (qi.String,))
    def unsubscribe(self, nameId: Any) -> bool:
        with self._lock:
            removed = self._subscribers.pop(_string("ALVideoDevice.unsubscribe", "nameId", nameId), None)
            if not self._subscribers:
                self._stream = None
            return removed is not None

    @qi.bind(qi.List(qi.String), ())
    def getSubscribers(self) -> list[str]:
        with self._lock:
            return list(self._subscribers)

    @qi.bind(OPTIONAL_IMAGE_SIGNATURE, (qi.String,))
    def getImageRemote(self, nameId: Any) -> tuple | None:
        method = "ALVideoDevice.getImageRemote"
        handle = _string(method, "nameId", nameId)
        with self._lock:
            if handle not in self._subscribers:
                raise NaoqiCallError(f"{method}: no subscriber {handle!r}; call subscribeCamera first")
            _, _, index = handle.rpartition("_")
            if int(index) >= self.MAX_SUBSCRIBERS_PER_NAME:
                return None  # past the per-name cap: null images
            camera, resolution, space = self._subscribers[handle]
            wanted = (camera, resolution)
            if self._stream != wanted:
                self._stream = wanted
                self._recent.clear()
                self._lock.notify_all()
            deliverable = self._deliverable(wanted)
            if deliverable is None:
                return None  # the stream has not delivered this camera's first image yet
            frame, stamp = deliverable
        image = frame.image_rgb if space == 11 else frame.image_rgb[:, :, ::-1]
        seconds = int(stamp)
        h, w = image.shape[:2]
        half_h = math.atan(w / 2 / frame.intrinsics.fx_px)
        half_v = math.atan(h / 2 / frame.intrinsics.fy_px)
        data = np.ascontiguousarray(image).tobytes()
        return (
            w,
            h,
            3,
            space,
            seconds,
            int((stamp - seconds) * 1e6),
            data,
            0 if camera == "top" else 1,
            half_h,
            -half_v,
            -half_h,
            half_v,
        )


class ALRobotPosture:
    def __init__(self, robot: RobotAdapter) -> None:
        self._robot = robot
        self._posture = "StandInit"

    @qi.bind(qi.Bool, (qi.String, qi.Float))
    def goToPosture(self, postureName: Any, maxSpeedFraction: Any) -> bool:
        method = "ALRobotPosture.goToPosture"
        name = _string(method, "postureName", postureName)
        fraction = _fraction(method, maxSpeedFraction)
        if name not in self.getPostureList():
            raise NaoqiCallError(f"{method}: unknown posture {name!r}; use one of {', '.join(self.getPostureList())}")
        result = _guard(method, lambda: self._robot.go_to_posture(name, fraction))
        if result.completed:
            self._posture = name
        return bool(result.completed)

    @qi.bind(qi.String, ())
    def getPosture(self) -> str:
        return self._posture

    @qi.bind(qi.List(qi.String), ())
    def getPostureList(self) -> list[str]:
        return [name for name in POSTURES if name != "Rest"]


class ALAutonomousLife:
    """Autonomous Life: a robot boots "solitary"; disabling it leaves the robot in rest (NAOqi's
    ALAutonomousLife docs: "disabled" sets the robot to rest), and only wakeUp stands it up again."""

    STATES = ("disabled", "solitary", "interactive", "safeguard")

    def __init__(self, robot: RobotAdapter) -> None:
        self._robot = robot
        self._state = "solitary"

    @qi.bind(qi.Void, (qi.String,))
    def setState(self, state: Any) -> None:
        method = "ALAutonomousLife.setState"
        value = _string(method, "state", state)
        if value not in self.STATES:
            raise NaoqiCallError(f"{method}: unknown state {value!r}; use {', '.join(self.STATES)}")
        if value == "disabled" and self._state != "disabled":
            _guard(method, self._robot.rest)
        self._state = value

    @qi.bind(qi.String, ())
    def getState(self) -> str:
        return self._state


FLOOR_KEY_INDEX = {key: i for i, key in enumerate(FLOOR_KEYS)}
MAX_LIST_KEYS = 1000


@qi.multiThreaded()
class ALMemory:
    """The reflexes' events, as ALMemory keeps them: getData answers an event's last value.

    Layouts (NAOqi's ALMotion event docs and what naoqi_driver publishes from them):
    ALMotion/MoveFailed = [cause, status (0 not started, 1 stopped), [x, y, z] obstacle in FRAME_ROBOT];
    ALMotion/Safety/ChainVelocityClipped = [[chain name, [x, y, z] obstacle in FRAME_ROBOT], ...];
    robotHasFallen = True once the robot has tipped over (ALMotion's fall manager).
    The lasers' and sonars' keys (`robot_adapters/floor_sensors.py`) answer what the body sees now.
    """

    def __init__(self, robot: RobotAdapter) -> None:
        self._robot = robot
        self._lock = threading.Lock()
        self._values: dict[str, Any] = {}

    def _collect(self) -> None:
        for event in self._robot.reflex_events():
            self._values[_event_key(event)] = _event_value(event)
        fault = self._robot.heartbeat().fault
        if fault is not None and fault.startswith("tipped"):
            self._values[FALLEN_KEY] = True  # the fall manager's event

    def _value(self, method: str, name: str) -> Any:
        if name in FLOOR_KEY_INDEX:  # the lasers and sonars, as the body sees its surroundings now
            return self._robot.floor_memory_values()[FLOOR_KEY_INDEX[name]]
        self._collect()
        if name not in self._values:
            raise NaoqiCallError(f"{method}: there is no data for {name!r}")
        return self._values[name]

    @qi.bind(qi.Dynamic, (qi.String,))
    def getData(self, key: Any) -> Any:
        name = _string("ALMemory.getData", "key", key)
        with self._lock:
            return self._value("ALMemory.getData", name)

    @qi.bind(qi.List(qi.Dynamic), (qi.Dynamic,))
    def getListData(self, keys: Any) -> list:
        """Several keys' values at once, in order (one sensor reading for all the floor keys)."""
        if not isinstance(keys, (list, tuple)) or len(keys) > MAX_LIST_KEYS:
            raise NaoqiCallError(f"ALMemory.getListData: keys must be a list of at most {MAX_LIST_KEYS} strings")
        names = [_string("ALMemory.getListData", "key", k) for k in keys]
        with self._lock:
            if any(n in FLOOR_KEY_INDEX for n in names):
                floor = self._robot.floor_memory_values()
            return [
                floor[FLOOR_KEY_INDEX[n]] if n in FLOOR_KEY_INDEX else self._value("ALMemory.getListData", n)
                for n in names
            ]


def _event_key(event: ReflexEvent) -> str:
    return MOVE_FAILED_KEY if event.kind == "MoveFailed" else VELOCITY_CLIPPED_KEY


def _event_value(event: ReflexEvent) -> list:
    where = [float(v) for v in event.obstacle_xyz]
    if event.kind == "MoveFailed":
        return [event.detail, event.status, where]
    return [[event.chain, where]]


def services_for(
    robot: RobotAdapter, version: NaoqiVersion = "2.5", camera_latency_s: float = 0.0
) -> dict[str, object]:
    return {
        "ALMotion": ALMotion(robot, version),
        "ALVideoDevice": ALVideoDevice(robot, camera_latency_s),
        "ALRobotPosture": ALRobotPosture(robot),
        "ALAutonomousLife": ALAutonomousLife(robot),
        "ALMemory": ALMemory(robot),
    }
