"""The app's live side: the robot, the grasp session running on it, teleop with a deadman, and the feeds.

One `AppRuntime` per server process. It opens the robot (the simulated Pepper in real time, a virtual
Pepper on loopback, or a real one by its NAOqi URL), runs at most one grasp session at a time on a
worker thread, and publishes the robot's state and camera frames to its listeners (the bus and the
3D view) at fixed rates. Every method is safe to call from any thread; operator commands are
validated (`backend.app.schemas`) before they get here.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from backend.app.schemas import CameraFrameInfo, DepthEstimateInfo, DetectionInfo, PlanInfo, RobotStateMessage
from backend.config import Settings
from backend.errors import AppCommandError, PepperGraspError, RobotAsleepError, RobotError, SessionStateError
from backend.mapping.world_map import MapSnapshot
from backend.perception.depth_cloud import depth_cloud
from backend.perception.factory import build_depth
from backend.planner.grasp_geometry import choose_hand, planned_base_path, stance_for
from backend.planner.machine import GraspMachine
from backend.planner.records import (
    FailureCause,
    LookRecord,
    Phase,
    PhaseRecord,
    RunMode,
    SessionEvent,
    SessionRecord,
)
from backend.util.images import encode_jpeg
from robot_adapters.interface import CameraFrame, RobotAdapter

log = logging.getLogger(__name__)
T = TypeVar("T")
SIGHTING_FRESH_S = 2.0  # the planner's boxes are drawn on frames this close to their look
DENSE_DEPTH = {"depth-anything-v2"}  # depth backends that give a whole map, shown as a cloud in the 3D view
# What a command that would move a resting robot is told: the way out, and what it will do.
RESTING = "the robot is resting (motors off): wake it up first (it will stand up)"
# (topic, message): "state", "frame", "cloud", "depth", "plan", "record", "event", "fault"
Listener = Callable[[str, Any], None]


@dataclass
class FramePacket:
    info: CameraFrameInfo
    jpeg: bytes


def state_message(adapter: RobotAdapter, camera: str | None) -> RobotStateMessage:
    s = adapter.state()
    return RobotStateMessage(
        time_s=s.time_s,
        joints_rad=dict(s.joints_rad),
        base_odometry={"x_m": s.base_odometry.x_m, "y_m": s.base_odometry.y_m, "theta_rad": s.base_odometry.theta_rad},
        hand_opening=dict(s.hand_opening),
        awake=s.awake,
        stopped=s.stopped,
        base_moving=s.base_moving,
        joints_moving=s.joints_moving,
        camera=camera,
    )


def _changes_the_robot(method: Callable[..., T]) -> Callable[..., T]:
    """A command whose effect a state taken before it ended may not show (see `fed_state`)."""

    @functools.wraps(method)
    def wrapper(self: AppRuntime, *args: Any, **kwargs: Any) -> T:
        try:
            return method(self, *args, **kwargs)
        finally:
            self._changed_at = time.monotonic()

    return wrapper


class AppRuntime:
    def __init__(
        self,
        settings: Settings,
        robot: str = "sim",
        scenario: str | None = None,
        trial: int = 0,
        store: Any | None = None,
        password: str | None = None,
    ) -> None:
        self.settings = settings
        self.robot = robot
        self.scenario = scenario
        self.trial = trial
        self.store = store
        self._password = password  # a NAOqi 2.9 robot's; kept here, never sent to a browser or the bus
        self.adapter: RobotAdapter | None = None
        self.truth = None  # the simulator's ground truth: for the sim-oracle perception only
        self.machine: GraspMachine | None = None
        self.camera = "top"
        self.fault: str | None = None
        self._listeners: list[Listener] = []
        self._lock = threading.RLock()
        self._stack = ExitStack()
        self._stop_feeds = threading.Event()
        self._threads: list[threading.Thread] = []
        self._worker: threading.Thread | None = None
        # The jog deadman: its own thread waits for the deadline, so nothing else (a slow state read, a
        # robot that raises) can delay the stop of a jog whose client went away.
        self._jog = threading.Condition()
        self._jog_until = 0.0
        self._jogging = False
        self._latest_frame: FramePacket | None = None
        self._recorded: tuple[str | None, float, int] = (None, -math.inf, 0)  # session, last frame's time, bytes
        self._robot_to_wall_s: float | None = None  # wall clock minus robot clock, from the state feed
        self._latest_raw_frame: CameraFrame | None = None
        self._latest_state: RobotStateMessage | None = None
        self._fed: tuple[float, RobotStateMessage] | None = None  # (monotonic time asked, state) of the feed's last
        self._changed_at = -math.inf  # monotonic time the last command that changes the robot ended
        self._last_sighting: LookRecord | None = None
        self.frames_published = 0
        self.virtual_process = None  # the virtual Pepper's process, for --robot virtual

    # -- lifecycle -----------------------------------------------------------------------

    def open(self) -> None:
        if self.settings.perception.detector == "ssd-oidv4" and not self.settings.perception.detector_model_path:
            from models.registry import ensure

            ensure("ssd-oidv4")  # the embedded detector: fetched (and hash-checked) on first use, then cached
        self.adapter = self._open_robot()
        # No wake_up: a real Pepper rests once Autonomous Life is off, and waking it stands it up, which
        # only the operator may ask for (`wake_up`).
        self.adapter.connect()
        feeds = [
            ("state-feed", self._state_loop),
            ("camera-feed", self._camera_loop),
            ("jog-deadman", self._jog_deadman),
        ]
        if self.settings.app.depth_cloud_rate_hz > 0 and self._dense_cameras():
            feeds.append(("depth-cloud", self._cloud_loop))
        for name, loop in feeds:
            thread = threading.Thread(target=loop, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def _open_robot(self) -> RobotAdapter:
        from robot_adapters.factory import RobotSpec, open_robot

        # The app runs the simulator against the clock (1.0 unless configured faster); never stepped.
        factor = self.settings.sim.realtime_factor or 1.0
        spec = RobotSpec(self.robot, self.scenario, self.trial, self._password, realtime_factor=factor)
        opened = self._stack.enter_context(open_robot(spec, self.settings))
        self.truth, self.virtual_process = opened.truth, opened.virtual_process
        return opened.adapter

    def close(self) -> None:
        self._stop_feeds.set()
        with self._jog:
            self._jog.notify_all()
        if self.machine is not None and not self.machine.finished:
            try:
                self.machine.stop()
            except PepperGraspError:
                pass
        for thread in self._threads:
            thread.join(timeout=2.0)
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        if self.adapter is not None:
            try:
                self.adapter.close()
            except PepperGraspError:
                pass
        self._stack.close()

    # -- listeners -------------------------------------------------------------------------

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        with self._lock:
            self._listeners.append(listener)

        def unsubscribe() -> None:
            with self._lock:
                if listener in self._listeners:
                    self._listeners.remove(listener)

        return unsubscribe

    def _publish(self, topic: str, message: Any) -> None:
        with self._lock:
            listeners = list(self._listeners)
        for listener in listeners:
            try:
                listener(topic, message)
            except Exception:  # a listener's failure must not stop the feeds
                log.exception("listener failed on %s", topic)

    def _on_machine(self, item: SessionRecord | PhaseRecord | SessionEvent | LookRecord) -> None:
        if isinstance(item, LookRecord):
            self._last_sighting = item
            estimate = DepthEstimateInfo.of_look(item)
            if estimate is not None:
                self._publish("depth", estimate)
            return
        if isinstance(item, SessionEvent):
            self._publish("event", item)
            if item.kind == "map":
                self._publish("map", MapSnapshot.model_validate(item.data))
        else:
            self._publish("record", item)
        self._publish("plan", self.plan())

    # -- feeds -------------------------------------------------------------------------------

    def _ticks(self, rate_hz: float) -> Iterator[None]:
        """At a fixed rate, whatever each turn takes (a turn longer than the period starts the next at once),
        until the feeds stop."""
        period = 1.0 / rate_hz
        due = time.monotonic() + period
        while not self._stop_feeds.wait(max(0.0, due - time.monotonic())):
            yield
            due = max(due + period, time.monotonic())

    def _state_loop(self) -> None:
        for _ in self._ticks(self.settings.app.state_rate_hz):
            try:
                asked_wall_s, asked_s = time.time(), time.monotonic()
                state = state_message(self.adapter, self.camera)
                # The robot's clock against this one (the state's time is taken during the call).
                self._robot_to_wall_s = (asked_wall_s + time.time()) / 2 - state.time_s
                if self.fault is not None:
                    self.fault = None
                    self._publish("fault", None)
            except RobotError as error:
                if self.fault is None:
                    self.fault = f"{type(error).__name__}: {error}"
                    self._publish("fault", self.fault)
                continue
            self._latest_state = state
            self._fed = (asked_s, state)  # when it was asked for: a command ending during the call outdates it
            self._publish("state", state)

    def _jog_deadman(self) -> None:
        """Stop the base when a jog has not been renewed by its deadline."""
        while not self._stop_feeds.is_set():
            with self._jog:
                if not self._jogging:
                    self._jog.wait()
                    continue
                remaining_s = self._jog_until - time.monotonic()
                if remaining_s > 0:
                    self._jog.wait(remaining_s)
                    continue
                self._jogging = False
            self._safe(lambda: self.adapter.move_toward(0.0, 0.0, 0.0))

    def _camera_loop(self) -> None:
        for _ in self._ticks(self.settings.app.camera_rate_hz):
            try:
                frame = self.adapter.camera_frame()
            except RobotError:
                continue
            self._latest_raw_frame = frame
            self._latest_frame = self._packet(frame)
            self.frames_published += 1
            self._publish("frame", self._latest_frame)
            self._record(self._latest_frame)

    def _record(self, packet: FramePacket) -> None:
        """Keep the live frame with the running session, at `record_frames_hz`, within `record_budget_mb`."""
        app, machine = self.settings.app, self.machine
        if app.record_frames_hz <= 0 or self.store is None or machine is None or machine.finished:
            return
        session_id = machine.session.id
        if self._recorded[0] != session_id:
            self._recorded = (session_id, -math.inf, 0)
        _, last_s, spent = self._recorded
        now = packet.info.capture_time_s
        if now - last_s < 1.0 / app.record_frames_hz or spent + len(packet.jpeg) > app.record_budget_mb * 1e6:
            return
        try:
            self.store.save_jpeg(
                session_id,
                f"live-{packet.info.camera}",
                packet.jpeg,
                (packet.info.width_px, packet.info.height_px),
                now,
                self._live_frame_data(packet),
                phase=machine.running_phase,
            )
        except PepperGraspError:
            log.exception("a live frame could not be kept")
            return
        self._recorded = (session_id, now, spent + len(packet.jpeg))

    def _live_frame_data(self, packet: FramePacket) -> dict[str, Any]:
        """What a kept live frame records beside its JPEG: its calibration and pose (for a replay's camera
        and transforms), and the robot's state when it was taken."""
        info = packet.info
        state = self._latest_state
        return {
            "camera": info.camera,
            "live": True,
            "fx_px": info.fx_px,
            "fy_px": info.fy_px,
            "cx_px": info.cx_px,
            "cy_px": info.cy_px,
            "T_base_camera": info.T_base_camera,
            "state": None if state is None else state.model_dump(mode="json"),
        }

    def _dense_cameras(self) -> set[str]:
        p = self.settings.perception
        return {c for c, backend in (("top", p.depth_top), ("bottom", p.depth_bottom)) if backend in DENSE_DEPTH}

    def _cloud_loop(self) -> None:
        """The latest frame's dense depth as a point cloud for the 3D view, at `depth_cloud_rate_hz`."""
        app = self.settings.app
        estimators: dict[str, Any] = {}
        last_time = None
        while not self._stop_feeds.wait(1.0 / app.depth_cloud_rate_hz):
            frame = self._latest_raw_frame
            if frame is None or frame.capture_time_s == last_time or frame.camera not in self._dense_cameras():
                continue
            last_time = frame.capture_time_s
            if frame.camera not in estimators:
                try:
                    estimators[frame.camera] = build_depth(self.settings.perception, frame.camera)
                except (PepperGraspError, ValueError, OSError, ImportError) as error:
                    log.warning("no depth cloud: %s; the 3D view goes without one", error)
                    return
            try:
                depth = estimators[frame.camera].dense(frame)
                cloud = depth_cloud(frame, depth, app.depth_cloud_stride_px, app.depth_cloud_max_range_m)
            except (PepperGraspError, ValueError) as error:  # this frame only (e.g. a corrupt image)
                log.warning("no depth cloud for the %s frame at %.2f s: %s", frame.camera, frame.capture_time_s, error)
                continue
            self._publish("cloud", cloud)

    def _packet(self, frame: CameraFrame) -> FramePacket:
        self.camera = frame.camera
        k = frame.intrinsics
        detections, target, age = [], None, None
        seen = self._last_sighting
        if (
            seen is not None
            and seen.camera == frame.camera
            and abs(frame.capture_time_s - seen.capture_time_s) < SIGHTING_FRESH_S
        ):
            detections = [DetectionInfo.of_box(box) for box in seen.detections]
            age = round(max(frame.capture_time_s - seen.capture_time_s, 0.0), 2)
            if seen.target is not None:
                target = DetectionInfo.of_box(seen.target, label="target")
        height, width = frame.image_rgb.shape[:2]
        info = CameraFrameInfo(
            camera=frame.camera,
            capture_time_s=frame.capture_time_s,
            width_px=width,
            height_px=height,
            T_base_camera=np.asarray(frame.T_base_camera).round(6).tolist(),
            fx_px=k.fx_px,
            fy_px=k.fy_px,
            cx_px=k.cx_px,
            cy_px=k.cy_px,
            detections=detections,
            target=target,
            look_age_s=age,
            captured_wall_s=None if self._robot_to_wall_s is None else frame.capture_time_s + self._robot_to_wall_s,
        )
        return FramePacket(info, encode_jpeg(frame.image_rgb, self.settings.app.jpeg_quality))

    def fed_state(self) -> RobotStateMessage | None:
        """The state feed's last state while it is fresh (younger than two feed periods, and taken after the
        last command from the API ended), else None."""
        fed = self._fed
        if fed is None or time.monotonic() - fed[0] > 2.0 / self.settings.app.state_rate_hz:
            return None
        if fed[0] <= self._changed_at:  # taken before a command ended: it may not show the command's effect
            return None
        return fed[1]

    def latest_state(self) -> RobotStateMessage:
        """The robot's state now; the last one known (with the fault) when it does not answer."""
        try:
            self._latest_state = state_message(self.adapter, self.camera)
        except RobotError as error:
            if self._latest_state is None:
                raise
            self.fault = self.fault or f"{type(error).__name__}: {error}"
        return self._latest_state

    def latest_frame(self) -> FramePacket | None:
        return self._latest_frame

    # -- sessions ------------------------------------------------------------------------------

    def plan(self) -> PlanInfo:
        m = self.machine
        if m is None:
            return PlanInfo()
        target = m.perceiver.target_in_base() if m.adapter is not None else None
        preview = m.pending_preview or m.plan.reach
        return PlanInfo(
            session_id=m.session.id,
            status=m.session.status.value,
            mode=m.session.mode,
            running_phase=m.running_phase,
            next_phase=m.next_phase,
            target_base_m=None if target is None else [round(float(v), 4) for v in target],
            target_uncertainty_m=m.perceiver.target_uncertainty_m() if target is not None else None,
            hand=m.plan.hand,
            preview_pending=m.pending_preview is not None,
            preview=None if preview is None else preview.preview(),
            phases=list(m.phases),
            base_path_base_m=self._planned_path(m, target),
        )

    def _planned_path(self, m: GraspMachine, target: np.ndarray | None) -> list[list[float]]:
        """Where the base means to go while the approach or refine lies ahead; nothing once it stands."""
        phase = m.running_phase or m.next_phase
        if target is None or phase not in (Phase.SEARCH, Phase.APPROACH, Phase.REFINE):
            return []
        g = self.settings.grasp
        heading = 0.0
        if m.plan.edge_normal_odom is not None:
            try:
                heading = self.adapter.state().base_odometry.theta_rad
            except RobotError:
                return []
        hand = m.plan.hand or choose_hand(target, g.hand)
        wanted, facing, _ = stance_for(hand, g, m.plan.edge_normal_odom, m.plan.edge_inside_m, heading)
        standoff = g.approach_standoff_m if phase in (Phase.SEARCH, Phase.APPROACH) else None
        return [[round(x, 4), round(y, 4)] for x, y in planned_base_path(target, wanted, facing, standoff)]

    def start_session(self, mode: RunMode) -> SessionRecord:
        self._require_awake()
        with self._lock:
            if self.machine is not None and not self.machine.finished:
                raise AppCommandError(f"session {self.machine.session.id} is still running: stop it first")
            machine = GraspMachine.create(
                self.adapter,
                self.settings,
                self.store,
                truth=self.truth,
                mode=mode,
                robot_name=self.robot if "://" not in self.robot else self.robot.split("@")[-1],
                scenario=self.scenario,
                trial=self.trial,
                listeners=(self._on_machine,),
            )
            machine.start()
            self.machine = machine
        if mode == RunMode.AUTONOMOUS:
            self._spawn(machine.run)
        self._publish("plan", self.plan())
        return machine.session

    def run_phase(self, phase: Phase | None) -> Phase:
        machine = self._require_machine()
        with self._lock:
            if self._worker is not None and self._worker.is_alive():
                raise AppCommandError("a phase is running: wait for it, or stop")
            chosen = phase or machine.next_phase
            if chosen is None:
                raise AppCommandError("no phase is left to run in this session")
            self._require_awake()
            self._spawn(lambda: machine.run_phase(chosen))
        return chosen

    def _spawn(self, body: Callable[[], Any]) -> None:
        def guarded() -> None:
            try:
                body()
            except SessionStateError as error:
                self._publish("fault", str(error))
            except Exception as error:  # the page hears of it; the server keeps serving
                log.exception("session worker failed")
                self._publish("fault", f"{type(error).__name__}: {error}")
            finally:  # the phase is over: the plan says so (no machine event follows its end)
                with contextlib.suppress(Exception):
                    self._publish("plan", self.plan())

        self._worker = threading.Thread(target=guarded, name="grasp-session", daemon=True)
        self._worker.start()

    def _require_machine(self) -> GraspMachine:
        if self.machine is None:
            raise AppCommandError("no session: start one first")
        return self.machine

    def pause(self) -> None:
        self._require_machine().pause()

    def resume_session(self) -> None:
        machine = self._require_machine()
        self._require_awake()
        machine.resume()

    def take_over(self) -> None:
        self._require_machine().take_over()

    def continue_autonomously(self) -> None:
        machine = self._require_machine()
        if machine.finished:
            raise AppCommandError("the session has ended")
        with self._lock:
            if self._worker is not None and self._worker.is_alive():
                raise AppCommandError("a phase is running: wait for it")
            self._require_awake()
            machine.go_autonomous()
            self._spawn(machine.run)

    def approve(self, approved: bool) -> None:
        self._require_machine().approve_preview(approved)

    def set_target_point(self, point: tuple[float, float, float]) -> list[float]:
        return [float(v) for v in self._require_machine().set_target_point(point)]

    def world_map(self) -> MapSnapshot:
        """The session's world map (empty before the first session)."""
        return MapSnapshot(time_s=0.0) if self.machine is None else self.machine.map_snapshot()

    def set_target_mapped(self, object_id: int) -> list[float]:
        return [float(v) for v in self._require_machine().set_target_mapped(object_id)]

    def set_target_pixel(self, camera: str, pixel: tuple[float, float]) -> list[float]:
        machine = self._require_machine()
        if self._worker is not None and self._worker.is_alive():
            raise AppCommandError("a phase is running: pick the target between phases")
        return [float(v) for v in machine.set_target_pixel(camera, pixel)]

    # -- teleop and safety --------------------------------------------------------------------------

    def _require_idle(self, what: str) -> None:
        if self._worker is not None and self._worker.is_alive():
            raise AppCommandError(f"a grasp phase is moving the robot: {what} waits until it ends (or stop)")

    def _require_awake(self) -> None:
        """Before work that moves the robot on the session worker, where a refusal would be a phase failure."""
        if not self.adapter.state().awake:
            raise AppCommandError(RESTING)

    @contextmanager
    def _motion(self) -> Iterator[None]:
        """A resting robot's refusal of a motion is the operator's 409 with the way out, not a robot fault."""
        try:
            yield
        except RobotAsleepError:
            raise AppCommandError(RESTING) from None

    @_changes_the_robot
    def jog(self, vx: float, vy: float, wz: float) -> dict:
        self._require_idle("teleop")
        a = self.settings.app
        vx, vy = (max(-a.max_jog_speed_mps, min(a.max_jog_speed_mps, v)) for v in (vx, vy))
        wz = max(-a.max_jog_yaw_rate_rad_s, min(a.max_jog_yaw_rate_rad_s, wz))
        with self._motion():
            sent = self.adapter.move_toward(vx, vy, wz)
        with self._jog:
            self._jogging = bool(vx or vy or wz)
            self._jog_until = time.monotonic() + a.jog_deadman_s
            self._jog.notify_all()
        return {
            "vx_mps": sent.vx_mps,
            "vy_mps": sent.vy_mps,
            "wz_rad_s": sent.wz_rad_s,
            "expires_in_s": a.jog_deadman_s,
        }

    @_changes_the_robot
    def head(self, yaw: float, pitch: float, duration_s: float) -> dict:
        self._require_idle("teleop")
        with self._motion():
            sent = self.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], duration_s)
        return {"names": list(sent.names), "angles_rad": list(sent.angles_rad), "clamped": list(sent.clamped)}

    @_changes_the_robot
    def arm(self, names: list[str], angles: list[float], duration_s: float) -> dict:
        self._require_idle("teleop")
        limits = self.adapter.joint_limits()
        unknown = [n for n in names if n not in limits]
        if unknown:
            raise AppCommandError(f"unknown joints {unknown}")
        with self._motion():
            sent = self.adapter.interpolate_angles(names, angles, duration_s)
        return {"names": list(sent.names), "angles_rad": list(sent.angles_rad), "clamped": list(sent.clamped)}

    @_changes_the_robot
    def hand(self, side: str, action: str) -> dict:
        self._require_idle("teleop")
        with self._motion():
            sent = self.adapter.open_hand(side) if action == "open" else self.adapter.close_hand(side)
        return {"side": sent.side, "opening": sent.achieved_opening}

    @_changes_the_robot
    def select_camera(self, camera: str) -> None:
        self._require_idle("switching cameras")
        self.adapter.select_camera(camera)  # type: ignore[arg-type]
        self.camera = camera

    @_changes_the_robot
    def estop(self) -> float:
        """Stop everything now; the seconds from here to the adapter's stop returning."""
        t0 = time.perf_counter()
        self._end_jog()
        if self.machine is not None and not self.machine.finished:
            self.machine.stop()
        else:
            self.adapter.stop()
        latency = time.perf_counter() - t0
        self._publish("plan", self.plan())
        return latency

    @_changes_the_robot
    def link_lost(self, message: str) -> None:
        """The link watchdog's stop: the robot's last router link closed, so no console can stop it any more.
        It stops as an e-stop does (latched); a running session ends `stopped`, its cause `link_lost`, with
        everything it recorded kept."""
        log.warning("%s: stopping the robot", message)
        self._end_jog()
        if self.machine is not None and not self.machine.finished:
            self.machine.stop(FailureCause.LINK_LOST, message)
        else:
            self._safe(self.adapter.stop)
        self._publish("plan", self.plan())

    @_changes_the_robot
    def release_stop(self) -> None:
        self._require_idle("releasing the stop")
        self.adapter.resume()

    def _end_jog(self) -> None:
        with self._jog:
            self._jogging = False
            self._jog.notify_all()

    # -- power: waking moves the whole body, so it happens only when the operator asks ---------------------

    @_changes_the_robot
    def wake_up(self, operator: str) -> None:
        """Motors on, and a resting robot stands up (StandInit, as NAOqi's wakeUp does). Refused while
        stopped: it is a motion."""
        self._require_idle("waking the robot")
        state = self.adapter.state()
        if state.stopped:
            raise AppCommandError("the robot is stopped: release the stop before waking it up (it will stand up)")
        log.info("%s wakes the robot up", operator)
        self.adapter.wake_up()

    @_changes_the_robot
    def rest(self, operator: str) -> None:
        """Rest posture, motors off: nothing moves until the operator wakes the robot. Refused while stopped,
        since going to the rest posture moves the whole body."""
        self._require_idle("putting the robot to rest")
        if self.adapter.state().stopped:
            raise AppCommandError("the robot is stopped: release the stop before putting it to rest (it crouches)")
        log.info("%s puts the robot to rest", operator)
        self._end_jog()
        self._safe(lambda: self.adapter.move_toward(0.0, 0.0, 0.0))  # a jog's base first: the deadman is off now
        self.adapter.rest()

    def _safe(self, call: Callable[[], Any]) -> None:
        try:
            call()
        except RobotError:
            pass
