"""The simulated Pepper behind the robot-adapter interface.

Time is the simulator's. With `realtime_factor > 0` a background thread steps
the world in step with the wall clock (the app); with 0 the world advances only
while a call waits for something (tests and benchmarks run as fast as the CPU
allows). Either way one control step is 20 ms of robot time: setpoints, base
motion with collision protection, physics, grasp bookkeeping.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from backend.config import SimSettings
from backend.errors import (
    RobotAsleepError,
    RobotConnectionError,
    RobotStoppedError,
    RobotTimeoutError,
    RobotTippedError,
)
from backend.geometry.camera import PinholeCamera
from backend.geometry.transforms import wrap_angle
from backend.kinematics.cameras import optical_frame
from backend.kinematics.urdf_model import RobotModel, load_urdf
from backend.pepper import ARMS, CAMERA_HFOV_DEG, CAMERA_VFOV_DEG, HAND_JOINTS, URDF_PATH
from robot_adapters import floor_sensors
from robot_adapters.interface import (
    MAX_BASE_SPEED_MPS,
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
from robot_adapters.postures import posture
from robot_adapters.sim.lens import through_lens, true_intrinsics, true_mounting
from robot_adapters.sim.motion import BaseController, BaseLimits, JointSetpoints, integrate_pose
from robot_adapters.sim.reflexes import arm_speed_fraction, security_breach
from robot_adapters.sim.tipping import BalanceMonitor
from robot_adapters.sim.world import SimWorld
from robot_adapters.watchdog import CommandWatchdog

HAND_OPEN = 0.98
HAND_CLOSED = 0.02
MOVING_RAD_S = 0.02  # a joint slower than this counts as still
ARM_CHAINS = {"right": "RArm", "left": "LArm"}
CLIP_EVENT_PERIOD_S = 0.5  # a clipped arm raises its event at most this often
MAX_REFLEX_EVENTS = 256  # kept until read


class SimRobotAdapter(RobotAdapter):
    def __init__(
        self,
        world: SimWorld,
        settings: SimSettings,
        seed: int = 0,
        lock: threading.RLock | None = None,
        watchdog_timeout_s: float | None = 0.4,  # None: no deadman (the virtual NAOqi robot, like the real one)
        calibration: Mapping[str, PinholeCamera] | None = None,  # per camera, from `pepper-grasp calibrate camera`
    ) -> None:
        self._world = world
        self._calibration = dict(calibration or {})
        self._settings = settings
        self._model: RobotModel = load_urdf(URDF_PATH)
        self._lock = lock or threading.RLock()
        self._tick = threading.Condition(self._lock)
        self._rng = np.random.default_rng([seed, 7])
        self._substeps = max(1, round(settings.control_dt_s / settings.physics_dt_s))
        self._dt = self._substeps * settings.physics_dt_s
        self._time_s = 0.0
        self._connected = False
        self._closed = False
        self._awake = True
        self._stopped = False
        self._stop_requested = False
        self._odometry = (0.0, 0.0, 0.0)
        self._camera = "top"
        self._resolution = (320, 240)
        self._camera_ready_s = 0.0
        self._floor_values: tuple[float, list[float]] | None = None  # (robot time, FLOOR_KEYS values)
        self._frame_slot_s = -math.inf  # the camera's clock: the slot of its last frame, on a grid of 1/fps
        self.last_capture_epoch_s: float | None = None  # wall clock at the last frame's exposure
        self._thread: threading.Thread | None = None
        start = posture("StandInit")
        start["RHandThumb"], start["LHandThumb"] = -start["RHand"], -start["LHand"]
        world.reset_joints(start)
        self._joints = JointSetpoints(world.max_speed, start)
        self._measured = dict(start)
        self._closing_hands: dict[str, float] = {}  # side -> robot time the paddles last moved
        self._base = BaseController(
            BaseLimits(
                settings.base_speed_mps,
                settings.base_yaw_rate_rad_s,
                settings.base_accel_mps2,
                settings.base_yaw_accel_rad_s2,
                settings.move_position_tolerance_m,
                settings.move_yaw_tolerance_rad,
            )
        )
        self._base_blocked = False
        self._base_has_moved = False  # in the current move: MoveFailed's status 1 (stopped) rather than 0
        self._arm_protection = True
        self._reflex_events: deque[ReflexEvent] = deque(maxlen=MAX_REFLEX_EVENTS)
        self._last_clip_event_s: dict[str, float] = {}
        self._watchdog_timeout_s = watchdog_timeout_s
        self._watchdog: CommandWatchdog | None = None
        self._fault: str | None = None
        self._balance = BalanceMonitor(self._dt, settings.balance_filter_s, settings.tip_persistence_s)
        self._tipped: str | None = None  # latched: a robot on its side does not get up by itself

    # ---------------------------------------------------------- lifecycle --

    def connect(self) -> None:
        with self._lock:
            if self._closed:
                raise RobotConnectionError("this simulated robot was closed; start a new simulation")
            self._connected = True
            if self._watchdog is None and self._watchdog_timeout_s is not None:
                self._watchdog = CommandWatchdog(self._watchdog_timeout_s, self._on_watchdog, "sim-watchdog")
            if self._settings.realtime_factor > 0 and self._thread is None:
                self._thread = threading.Thread(target=self._run_realtime, name="sim-loop", daemon=True)
                self._thread.start()

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._halt()
            self._closed = True
            self._connected = False
            self._tick.notify_all()
        if self._watchdog is not None:
            self._watchdog.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _on_watchdog(self) -> None:
        with self._lock:
            moving = self._base.active or not self._joints.settled(self._joints.setpoint)
            if moving and not self._closed:
                self._halt()
                self._fault = self._watchdog.last_expiry if self._watchdog else "watchdog stopped motion"

    def _renew(self) -> None:
        if self._watchdog is not None:
            self._watchdog.renew()

    def _arm(self) -> None:
        self._fault = None
        if self._watchdog is not None:
            self._watchdog.arm()

    def _busy(self):
        return self._watchdog.busy() if self._watchdog is not None else contextlib.nullcontext()

    def _require_connected(self) -> None:
        self._renew()
        if not self._connected:
            raise RobotConnectionError("the simulated robot is not connected; call connect()")

    def _require_motion_allowed(self) -> None:
        self._require_connected()
        if self._tipped is not None:
            raise RobotTippedError(self._tipped)
        if self._stopped:
            raise RobotStoppedError("the robot is stopped; call resume() before moving it")
        if not self._awake:
            raise RobotAsleepError("the motors are off; call wake_up() before moving the robot")

    # --------------------------------------------------------------- time --

    def _run_realtime(self) -> None:
        wall0, sim0 = time.monotonic(), self._time_s
        while True:
            with self._lock:
                if self._closed:
                    return
                self._control_step()
                self._tick.notify_all()
                ahead_s = (self._time_s - sim0) / self._settings.realtime_factor - (time.monotonic() - wall0)
            if ahead_s > 0:
                time.sleep(ahead_s)
            elif ahead_s < -0.5:  # fell behind (a long render): re-anchor rather than race
                wall0, sim0 = time.monotonic(), self._time_s

    def _advance_until(self, done: Callable[[], bool], timeout_s: float | None) -> bool:
        """Let robot time pass until `done()` or the timeout (robot seconds); True if done.

        Call without holding the lock: other threads (stop, state) get in between control steps.
        """
        with self._busy():
            return self._advance(done, timeout_s)

    def _advance(self, done: Callable[[], bool], timeout_s: float | None) -> bool:
        with self._lock:
            deadline = math.inf if timeout_s is None else self._time_s + timeout_s
        while True:
            with self._lock:
                if done():
                    return True
                if self._closed:
                    raise RobotConnectionError("the simulated robot was closed while a command was running")
                if self._tipped is not None:
                    raise RobotTippedError(self._tipped)
                if self._time_s >= deadline - 1e-9:
                    return False
                if self._thread is None:
                    self._control_step()
                else:
                    self._tick.wait(timeout=1.0)
            if self._thread is None:
                time.sleep(0)  # yield to threads waiting for the lock

    def wait(self, duration_s: float) -> None:
        check_finite(duration_s=duration_s)
        self._require_connected()
        with self._lock:
            until = self._time_s + max(0.0, duration_s)
        self._advance_until(lambda: self._time_s >= until - 1e-9, None)

    def _control_step(self) -> None:
        self._world.run(self._control_step_in_world)

    def _control_step_in_world(self) -> None:
        w, dt = self._world, self._dt
        if self._stop_requested:
            self._halt()
            self._stop_requested = False
        self._time_s += dt
        self._step_base(dt)
        # A copy: the thumbs mirror their hand here, in what is sent, not in the controller's own setpoints
        # (its goals for them never change, so writing there would leave the joints "moving" for ever).
        setpoints = dict(self._joints.step(dt, self._arm_speed_share()))
        setpoints["RHandThumb"], setpoints["LHandThumb"] = -setpoints["RHand"], -setpoints["LHand"]
        w.apply_setpoints(setpoints, motors_on=self._awake)
        w.step_physics(self._substeps)
        before = self._measured
        self._measured = w.joint_positions()
        self._update_grasps(before)
        self._watch_balance()

    def _watch_balance(self) -> None:
        if self._tipped is not None:
            return
        reason = self._balance.update(self._world.centre_of_mass_base())
        if reason is not None:
            # What the fall manager leaves: everything halted, the motors off, the fault latched.
            self._tipped = reason
            self._halt()
            self._awake = False

    def _step_base(self, dt: float) -> None:
        if not self._base.active:
            return
        velocity = self._base.step(self._odometry, dt)
        if not any(velocity):
            return
        # The world moves by the command plus actuation error; odometry reads it with its own error.
        noise = self._world.spec.actuation_noise
        actual = tuple(v * (1 + noise * self._rng.standard_normal()) for v in velocity) if noise else velocity
        target = integrate_pose(self._world.true_pose, actual, dt)
        breach = self._security_breach(target, actual)
        where = breach.point_xyz if breach is not None else self._world.base_blocked_at(target)
        if where is not None:
            self._base.halt()
            self._base_blocked = True
            self._record("MoveFailed", "Base", "Safety", int(self._base_has_moved), where)
            return
        self._base_has_moved = True
        self._world.place_base(target)
        odo_noise = self._world.spec.odometry_noise
        sensed = tuple(v * (1 + odo_noise * self._rng.standard_normal()) for v in actual) if odo_noise else actual
        self._odometry = integrate_pose(self._odometry, sensed, dt)

    def _security_breach(self, target: tuple[float, float, float], velocity):
        """The obstacle inside the base's speed-dependent security zone at `target`, if any."""
        s = self._settings
        yaw = self._world.true_pose[2]
        c, sn = math.cos(yaw), math.sin(yaw)
        world_velocity = (c * velocity[0] - sn * velocity[1], sn * velocity[0] + c * velocity[1])
        reach = max(s.orthogonal_security_distance_m, s.tangential_security_distance_m)
        points = self._world.security_points(target, reach)
        return security_breach(
            points,
            world_velocity,
            s.tangential_security_distance_m,
            s.orthogonal_security_distance_m,
            MAX_BASE_SPEED_MPS,
        )

    def _arm_speed_share(self) -> dict[str, float]:
        """Per arm joint, the share of its speed left by the arm protection (absent: full speed)."""
        if not self._arm_protection:
            return {}
        s = self._settings
        share: dict[str, float] = {}
        for side, chain in ARM_CHAINS.items():
            joints = ARMS[side].joints
            if self._joints.settled(joints):
                continue
            nearest = self._world.arm_obstacle(side, s.arm_clip_full_speed_distance_m)
            if nearest is None:
                continue
            fraction = arm_speed_fraction(nearest[0], s.arm_clip_full_speed_distance_m, s.arm_clip_floor_fraction)
            share.update(dict.fromkeys(joints, fraction))
            if self._time_s - self._last_clip_event_s.get(chain, -math.inf) >= CLIP_EVENT_PERIOD_S:
                self._last_clip_event_s[chain] = self._time_s
                self._record("ChainVelocityClipped", chain, f"{fraction:.2f}", 0, nearest[1])
        return share

    def _record(self, kind, chain: str, detail: str, status: int, point_world) -> None:
        x, y, yaw = self._world.true_pose
        dx, dy = point_world[0] - x, point_world[1] - y
        c, s = math.cos(yaw), math.sin(yaw)
        obstacle = (c * dx + s * dy, -s * dx + c * dy, float(point_world[2]))
        self._reflex_events.append(ReflexEvent(self._time_s, kind, chain, detail, status, obstacle))

    def reflex_events(self) -> list[ReflexEvent]:
        with self._lock:
            events = list(self._reflex_events)
            self._reflex_events.clear()
            return events

    def set_arm_protection(self, enabled: bool) -> bool:
        self._require_connected()
        with self._lock:
            if not enabled and not self._settings.arm_protection_can_be_disabled:
                return False
            self._arm_protection = bool(enabled)
            return True

    def _update_grasps(self, before: dict[str, float]) -> None:
        w = self._world
        for side, joint in (("right", "RHand"), ("left", "LHand")):
            closing = self._joints.goal[joint] < self._measured[joint] - 1e-4
            opening = self._joints.goal[joint] > self._measured[joint] + 1e-3
            if side in self._closing_hands and abs(self._measured[joint] - before[joint]) > 1e-4:
                self._closing_hands[side] = self._time_s
            if opening and side in w.attachments:
                w.detach(side)
            if self._settings.grasp_mode == "attach" and closing and side not in w.attachments:
                for body in w.held_by_both_paddles(side):
                    # Heavier than the hand can lift: it slips out instead of being held.
                    if w.mass_of(body) <= self._settings.hand_payload_kg:
                        w.attach(side, body)
                        break

    def _halt(self) -> None:
        self._base.halt()
        self._joints.freeze(self._measured, keep=HAND_JOINTS)  # a stop must not drop what a hand holds
        self._closing_hands.clear()

    # -------------------------------------------------------------- state --

    def state(self) -> RobotState:
        self._require_connected()
        with self._lock:
            velocities = self._world.joint_velocities()
            return RobotState(
                time_s=self._time_s,
                joints_rad=self._public_joints(),
                base_odometry=BasePose(*self._odometry),
                hand_opening={"right": self._measured["RHand"], "left": self._measured["LHand"]},
                awake=self._awake,
                stopped=self._stopped,
                base_moving=self._base.active,
                joints_moving=any(abs(v) > MOVING_RAD_S for v in velocities.values())
                or not self._joints.settled(self._joints.setpoint),
            )

    def _public_joints(self) -> dict[str, float]:
        return {n: v for n, v in self._measured.items() if not n.endswith("HandThumb")}

    def joint_limits(self) -> dict[str, tuple[float, float]]:
        return {n: lim for n, lim in self._world.limits.items() if not n.endswith("HandThumb")}

    def heartbeat(self) -> Health:
        self._renew()
        with self._lock:
            return Health(self._connected, self._time_s, self._awake, self._stopped, self._tipped or self._fault)

    # ------------------------------------------------------ floor sensors --

    def floor_memory_values(self) -> list[float]:
        """The lasers' and sonars' ALMemory values (`floor_sensors.FLOOR_KEYS`, in order) as the robot's body
        sees its surroundings now; a new set every LASER_PERIOD_S of robot time, as the lasers refresh."""
        self._require_connected()
        with self._lock:
            cached = self._floor_values
            if cached is not None and self._time_s - cached[0] < floor_sensors.LASER_PERIOD_S - 1e-9:
                return list(cached[1])
            values = self._world.run(self._read_floor_sensors)
            self._floor_values = (self._time_s, values)
            return list(values)

    def _read_floor_sensors(self) -> list[float]:
        fs = floor_sensors
        origins, directions, sonar_rays = [], [], []
        for mount in fs.LASER_MOUNTS.values():
            for segment in range(1, fs.LASER_SEGMENTS + 1):
                angle = mount.yaw_rad + fs.segment_angle_rad(segment)
                origins.append((mount.x_m, mount.y_m, mount.z_m))
                directions.append((math.cos(angle), math.sin(angle), 0.0))
        half_cone = fs.SONAR_CONE_RAD / 2 * 0.8  # rays just inside the cone's edge
        for mount in fs.SONAR_MOUNTS.values():
            # The cone sampled by a fan of rays, level and along the sonar's upward tilt (the lower half of
            # the cone, which would meet the floor, is left out: the echo of the floor is filtered on the
            # robot); the sonar reports the nearest echo.
            for yaw in (-half_cone, 0.0, half_cone):
                for pitch in (0.0, mount.pitch_up_rad):
                    sonar_rays.append(len(origins))
                    a, c = mount.yaw_rad + yaw, math.cos(pitch)
                    origins.append((mount.x_m, mount.y_m, mount.z_m))
                    directions.append((c * math.cos(a), c * math.sin(a), math.sin(pitch)))
        distances = self._world.ray_distances(np.array(origins), np.array(directions), fs.LASER_NO_RETURN_M)
        values: list[float] = []
        for i in range(len(fs.LASER_MOUNTS)):
            for segment in range(1, fs.LASER_SEGMENTS + 1):
                d = distances[i * fs.LASER_SEGMENTS + segment - 1]
                d = fs.LASER_NO_RETURN_M if not math.isfinite(d) else float(d)
                angle = fs.segment_angle_rad(segment)
                values += [d * math.cos(angle), d * math.sin(angle)]  # in the laser's own frame
        for k in range(len(fs.SONAR_MOUNTS)):
            echo = float(np.min(distances[sonar_rays[6 * k : 6 * k + 6]]))
            if not math.isfinite(echo) or echo >= fs.SONAR_MAX_M:
                values.append(fs.SONAR_MAX_M)  # nothing within range
            else:
                values.append(max(fs.SONAR_MIN_M, round(echo / fs.SONAR_RESOLUTION_M) * fs.SONAR_RESOLUTION_M))
        return values

    def floor_scan(self) -> floor_sensors.FloorScan:
        with self._lock:
            values = self.floor_memory_values()
            return floor_sensors.floor_scan_from_memory(self._floor_values[0], values)

    # ------------------------------------------------------------ cameras --

    def select_camera(self, camera: str, resolution: str = "qvga") -> None:
        size = check_camera(camera, resolution)
        self._require_connected()
        with self._lock:
            if (camera, size) != (self._camera, self._resolution):
                self._camera, self._resolution = camera, size
                self._camera_ready_s = self._time_s + self._settings.camera_switch_s

    def camera_frame(self, timeout_s: float = 2.0) -> CameraFrame:
        self._require_connected()
        period = 1.0 / self._settings.camera_fps
        with self._lock:
            # Frames come at the camera's rate, after any camera switch has settled.
            next_slot = max(self._camera_ready_s, self._frame_slot_s + period)
        if not self._advance_until(lambda: self._time_s >= next_slot - 1e-9, timeout_s):
            raise RobotTimeoutError(f"no camera frame within {timeout_s} s")
        with self._lock:
            self.last_capture_epoch_s = time.time()  # the shutter, on the wall clock (a virtual Pepper's stamp)
            nominal = PinholeCamera.from_fov(*self._resolution, CAMERA_HFOV_DEG, CAMERA_VFOV_DEG)
            T_base_camera = self._model.fk(optical_frame(self._camera), self._measured)
            # Rendered as the camera really is; reported as the software believes it (nominal, or calibrated).
            true = self._world.spec.cameras[self._camera]
            T_world_camera = self._world.T_world_base() @ T_base_camera @ true_mounting(true)
            lens = true_intrinsics(nominal, true)
            # The scene at the shutter, drawn after the lock is let go (by the render twin), or drawn now.
            poses = self._world.poses_for_twin()
            if poses is None:
                image, segmentation = through_lens(lens, lambda pinhole: self._world.render(pinhole, T_world_camera))
            camera, capture_time_s = self._camera, self._time_s
            believed = self._believed_intrinsics(camera, nominal)
            joints, odometry = self._public_joints(), BasePose(*self._odometry)
            # The camera runs on its own clock, not the 50 Hz control step: the next frame is due a period after
            # this one's slot (the latest slot passed: a frame not fetched is gone), whenever the step lands.
            missed = max(0, math.floor((capture_time_s - next_slot) / period + 1e-9))
            self._frame_slot_s = next_slot + missed * period
        if poses is not None:
            image, segmentation = through_lens(
                lens, lambda pinhole: self._world.render_posed(poses, pinhole, T_world_camera)
            )
        with self._lock:
            self._world.last_segmentation = (capture_time_s, camera, segmentation)
        return CameraFrame(
            camera=camera,
            image_rgb=image,
            intrinsics=believed,
            capture_time_s=capture_time_s,
            joints_rad=joints,
            base_odometry=odometry,
            T_base_camera=T_base_camera,
        )

    def _believed_intrinsics(self, camera: str, nominal: PinholeCamera) -> PinholeCamera:
        """What the robot's software holds for this camera: its calibration where one was loaded."""
        calibrated = self._calibration.get(camera) if self._calibration else None
        return nominal if calibrated is None else calibrated.scaled_to(nominal.width_px, nominal.height_px)

    # --------------------------------------------------------------- base --

    def move_to(
        self, x_m: float, y_m: float, theta_rad: float, timeout_s: float = 30.0, speed_mps: float | None = None
    ) -> MoveCommand:
        check_finite(x_m=x_m, y_m=y_m, theta_rad=theta_rad, timeout_s=timeout_s)
        cap = check_speed_cap(speed_mps)
        with self._lock:
            self._require_motion_allowed()
            t0, start = self._time_s, self._odometry
            c, s = math.cos(start[2]), math.sin(start[2])
            goal = (start[0] + c * x_m - s * y_m, start[1] + s * x_m + c * y_m, wrap_angle(start[2] + theta_rad))
            self._base_blocked = False
            self._base_has_moved = False
            self._base.go_to(goal, cap)
        finished = self._advance_until(
            lambda: self._base.goal is None or self._stopped or self._base_blocked, timeout_s
        )
        with self._lock:
            if not finished:
                self._base.halt()
            done = finished and self._base.at_goal(self._odometry) and not self._stopped and not self._base_blocked
            dx, dy = self._odometry[0] - start[0], self._odometry[1] - start[1]
            achieved = BasePose(c * dx + s * dy, -s * dx + c * dy, wrap_angle(self._odometry[2] - start[2]))
            return MoveCommand(
                x_m=float(x_m),
                y_m=float(y_m),
                theta_rad=float(theta_rad),
                completed=done,
                interrupted=self._stopped,
                blocked_by_obstacle=self._base_blocked,
                timed_out=not finished,
                achieved=achieved,
                duration_s=self._time_s - t0,
            )

    def move_toward(self, vx_mps: float, vy_mps: float, wz_rad_s: float) -> VelocityCommand:
        command = clamp_base_velocity(vx_mps, vy_mps, wz_rad_s)
        with self._lock:
            self._require_motion_allowed()
            self._base_blocked = False
            self._base_has_moved = False
            self._base.drive(command.vx_mps, command.vy_mps, command.wz_rad_s)
            if command.vx_mps or command.vy_mps or command.wz_rad_s:
                self._arm()
        return command

    # ------------------------------------------------------------- joints --

    def set_angles(self, names: Sequence[str], angles_rad: Sequence[float], fraction_max_speed: float) -> JointCommand:
        fraction = clamp_fraction(fraction_max_speed)
        names, sent, clamped = clamp_joint_command(names, angles_rad, self.joint_limits())
        with self._lock:
            self._require_motion_allowed()
            self._joints.head_for(dict(zip(names, sent, strict=True)), fraction)
            self._arm()
        return JointCommand(names, sent, clamped, fraction_max_speed=fraction)

    def interpolate_angles(
        self,
        names: Sequence[str],
        angles_rad: Sequence[float],
        duration_s: float,
        timeout_s: float | None = None,
        settle: bool = True,
    ) -> JointCommand:
        """Blocks until the joints have settled on the goal (the port's promise). `settle=False` returns when
        the commanded trajectory ends instead, as NAOqi's angleInterpolation does (the virtual Pepper's)."""
        check_finite(duration_s=duration_s)
        names, sent, clamped = clamp_joint_command(names, angles_rad, self.joint_limits())
        with self._lock:
            self._require_motion_allowed()
            duration = self._joints.interpolate(dict(zip(names, sent, strict=True)), max(0.0, duration_s))
        # Arm speed clipping slows the trajectory itself: allow for the slowest it can be.
        limit = timeout_s if timeout_s is not None else duration / self._settings.arm_clip_floor_fraction + 2.0
        done = self._advance_until(lambda: self._stopped or self._joints.settled(names), limit)
        completed = done and not self._stopped and (not settle or self._settled_measured(names, sent))
        return JointCommand(names, sent, clamped, duration_s=duration, completed=completed)

    def commanded_angles(self) -> dict[str, float]:
        """What the joints are told to be at now (NAOqi's getAngles with useSensors false)."""
        with self._lock:
            return {n: float(v) for n, v in self._joints.setpoint.items()}

    def _settled_measured(self, names, sent) -> bool:
        # Setpoints are done; give the motors a moment to catch up with the last one.
        target = dict(zip(names, sent, strict=True))
        tolerance = self._settings.joint_settled_rad

        def close() -> bool:
            return all(abs(self._measured[n] - target[n]) <= tolerance for n in names)

        return self._advance_until(lambda: self._stopped or close(), 0.5) and not self._stopped

    def go_to_posture(self, name: str, fraction_max_speed: float = 0.5) -> JointCommand:
        fraction = clamp_fraction(fraction_max_speed)
        goals = posture(name)
        with self._lock:
            slowest = max(abs(v - self._measured[n]) / (self._world.max_speed[n] * fraction) for n, v in goals.items())
        return self.interpolate_angles(list(goals), list(goals.values()), slowest)

    # -------------------------------------------------------------- hands --

    def _move_hand(self, side: str, opening: float, timeout_s: float) -> HandCommand:
        joint = hand_joint(side)
        check_finite(timeout_s=timeout_s)
        with self._lock:
            self._require_motion_allowed()
            self._joints.head_for({joint: opening}, 1.0)
            self._closing_hands[side] = self._time_s

        def finished() -> bool:
            if self._stopped or abs(self._measured[joint] - opening) <= self._settings.joint_settled_rad:
                return True
            # Paddles that stopped on an object: done once they have not moved for a while.
            return self._time_s - self._closing_hands.get(side, self._time_s) >= self._settings.hand_stall_s

        done = self._advance_until(finished, timeout_s)
        with self._lock:
            self._closing_hands.pop(side, None)
            return HandCommand(side, opening, self._measured[joint], completed=done and not self._stopped)

    def open_hand(self, side: str, timeout_s: float = 3.0) -> HandCommand:
        return self._move_hand(side, HAND_OPEN, timeout_s)

    def close_hand(self, side: str, timeout_s: float = 3.0) -> HandCommand:
        return self._move_hand(side, HAND_CLOSED, timeout_s)

    # ------------------------------------------------------------- safety --

    def stop(self) -> None:
        """Latched until resume(). Halts at once when nothing is stepping, else before the next control step."""
        self._stopped = True
        self._stop_requested = True
        if self._lock.acquire(blocking=False):
            try:
                self._halt()
                self._stop_requested = False
                self._tick.notify_all()
            finally:
                self._lock.release()

    # -- finer stops, for the virtual NAOqi endpoint (ALMotion's stopMove and killAll do not latch) --

    def halt_base(self) -> None:
        with self._lock:
            self._base.halt()
            self._tick.notify_all()

    def halt_joints(self) -> None:
        with self._lock:
            self._joints.freeze(self._measured, keep=HAND_JOINTS)
            self._tick.notify_all()

    def resume(self) -> None:
        self._require_connected()
        with self._lock:
            self._stopped = False

    def wake_up(self) -> None:
        """Motors on; a resting robot then stands up to StandInit, as NAOqi's wakeUp does."""
        was_resting = not self.motors_on()
        if was_resting and not self._stopped:
            self.go_to_posture("StandInit", 0.5)

    def motors_on(self) -> bool:
        """Stiffness on where the joints are (NAOqi's setStiffnesses); returns whether they were on already."""
        self._require_connected()
        with self._lock:
            if self._tipped is not None:
                raise RobotTippedError(self._tipped)
            was_on = self._awake
            self._joints.freeze(self._measured)
            self._awake = True
            return was_on

    def rest(self) -> None:
        self._require_connected()
        if self._awake and not self._stopped:
            self.go_to_posture("Rest", 0.3)
        with self._lock:
            self._halt()
            self._awake = False
