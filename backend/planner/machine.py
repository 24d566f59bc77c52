"""The grasp phase machine: one session, run autonomously or stepped through by an operator, with the same code.

    machine = GraspMachine.create(adapter, settings, store)
    machine.start()
    machine.run()                 # autonomous: phases chain until lifted, failed or stopped
    # or, step-through:
    machine.run_phase()           # the next phase (or a named one: retry, skip ahead)

Each phase is recorded as it runs (its inputs, every look, every command as sent, its outcome and
cause); observations and commands also go to the store as events the moment they happen, so a
killed process loses nothing but the phase's ending. Operator controls (stop, pause, resume, take
over, approve the reach preview, pick a target) may come from any thread.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from backend.config import GraspSettings, Settings
from backend.errors import (
    MapError,
    ObjectCutOff,
    PepperGraspError,
    PhaseFailure,
    RobotError,
    SessionStateError,
    TargetRejected,
)
from backend.geometry.transforms import apply, invert
from backend.kinematics.ik import Kinematics
from backend.kinematics.urdf_model import RobotModel, load_urdf
from backend.mapping.world_map import MapSnapshot, WorldMap
from backend.pepper import CAMERAS, URDF_PATH
from backend.planner.context import GraspPlan, PhaseContext, ReachPlan, RecordingAdapter, run_guarded
from backend.planner.grasp_geometry import aim_head, choose_hand, planned_base_path, stance_for
from backend.planner.name_check import name_check
from backend.planner.payload import checked_declared_mass
from backend.planner.perceiver import Perceiver
from backend.planner.phases import PHASE_BODIES, recover_arm
from backend.planner.records import (
    PHASE_ORDER,
    FailureCause,
    LookRecord,
    Phase,
    PhaseOutcome,
    PhaseRecord,
    PlanInfo,
    RunMode,
    SessionEvent,
    SessionRecord,
    SessionStatus,
    SessionTarget,
    jsonable,
)
from backend.planner.target_input import checked_target
from robot_adapters.interface import ReflexEvent, RobotAdapter

Listener = Callable[[SessionRecord | PhaseRecord | SessionEvent | LookRecord], None]
# Not a tunable: how often a wait (a pause, the reach preview's approval) checks for the operator's word; no
# robot or room changes it. The [grasp] settings hold the tunables.
APPROVAL_POLL_S = 0.05
ENDING_CAUSES = (
    FailureCause.STOPPED_BY_OPERATOR,
    FailureCause.LINK_LOST,
    FailureCause.ROBOT_FAULT,
    FailureCause.TIPPED,
    FailureCause.TIMEOUT,
    FailureCause.HATCH_OPEN,
    FailureCause.LOW_BATTERY,
)


class GraspMachine:
    def __init__(
        self,
        adapter: RobotAdapter,
        perceiver: Perceiver,
        kinematics: Kinematics,
        model: RobotModel,
        settings: Settings,
        store: Any | None = None,  # a SessionStore; None keeps the session in memory only
        mode: RunMode = RunMode.AUTONOMOUS,
        robot_name: str = "sim",
        scenario: str | None = None,
        seed: int | None = None,
        trial: int | None = None,
        listeners: tuple[Listener, ...] = (),
    ) -> None:
        self.adapter = adapter
        self.perceiver = perceiver
        self.maps_after: dict[Phase, MapSnapshot] = {}  # the world map as each phase (its last run) left it
        self.kinematics = kinematics
        self.model = model
        self.settings = settings
        self.store = store
        self.listeners = list(listeners)
        self.plan = GraspPlan()
        self.phases: list[PhaseRecord] = []
        self.next_phase: Phase | None = Phase.SEARCH
        self.session = SessionRecord(
            id=time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:6],
            started_wall_s=time.time(),
            mode=mode,
            robot=robot_name,
            scenario=scenario,
            seed=seed,
            trial=trial,
            parameters=settings.grasp.model_dump(mode="json"),
            target=SessionTarget(label=settings.perception.target_label),
        )
        self._lock = threading.RLock()
        self._running_phase: Phase | None = None
        self._paused = threading.Event()
        self._stop_requested = threading.Event()
        self._stop_why = (FailureCause.STOPPED_BY_OPERATOR, "stopped by the operator")  # what `stop` was told
        self._approval: bool | None = None
        self.pending_preview: ReachPlan | None = None
        self._started_robot_s = 0.0

    @classmethod
    def create(
        cls,
        adapter: RobotAdapter,
        settings: Settings,
        store: Any | None = None,
        truth: Any | None = None,  # the simulator's ground truth, only for sim-oracle perception
        target_label: str | None = None,  # a class of the detector's label map, in any case; None: the configured
        target_text: str | None = None,  # the text printed on it ("Ibuprofen"); None: the class alone decides
        **kwargs: Any,
    ) -> GraspMachine:
        from backend.perception.factory import build_depth, build_look, resolve_target_label
        from backend.perception.support_plane import SupportPlane

        # The session's target: named for it, else the configured one; spelt as the detector's label map does.
        label = resolve_target_label(settings.perception, target_label or settings.perception.target_label)
        settings = settings.model_copy(
            update={"perception": settings.perception.model_copy(update={"target_label": label})}
        )
        look = build_look(settings.perception, truth)
        support = SupportPlane(settings.perception.support_height_m)  # one plane for both cameras and the phases
        depth = {camera: build_depth(settings.perception, camera, truth, support=support) for camera in CAMERAS}
        perceiver = Perceiver(adapter, look, depth, settings, support=support, world_map=WorldMap(settings.mapping))
        target_text = target_text if target_text is not None else settings.perception.target_text
        if target_text is not None:
            perceiver.names = name_check(settings, target_text, truth)
        machine = cls(adapter, perceiver, Kinematics(settings.ik), load_urdf(URDF_PATH), settings, store, **kwargs)
        machine.session.target.text = None if perceiver.names is None else perceiver.names.text
        return machine

    # -- lifecycle ---------------------------------------------------------------------

    @property
    def running_phase(self) -> Phase | None:
        return self._running_phase

    @property
    def finished(self) -> bool:
        return self.session.status != SessionStatus.RUNNING

    def start(self) -> SessionRecord:
        state = self.adapter.state()
        if state.stopped:
            raise SessionStateError("the robot is stopped: release the stop (resume) before starting a session")
        self._started_robot_s = state.time_s
        if self.store is not None:
            self.store.create_session(self.session)
        self._emit(self.session)
        self._event("session_started", data={"mode": self.session.mode.value})
        return self.session

    def run(self) -> SessionRecord:
        """Chain phases until the session ends, the operator takes over (step mode), or it is stopped."""
        while not self.finished and self.session.mode == RunMode.AUTONOMOUS:
            while self._paused.is_set() and not self._stop_requested.is_set():
                time.sleep(APPROVAL_POLL_S)
            if self._stop_requested.is_set():
                self._finish(SessionStatus.STOPPED, *self._stop_why)
                break
            self.run_phase()
        return self.session

    def run_phase(self, phase: Phase | None = None) -> PhaseRecord:
        """Run `phase`, or the next one; afterwards `next_phase` says what comes next (None: the session ended)."""
        with self._lock:
            if self.finished:
                raise SessionStateError(f"the session has ended ({self.session.status.value})")
            if self._running_phase is not None:
                raise SessionStateError(f"the {self._running_phase.value} phase is running")
            phase = phase or self.next_phase
            if phase is None:
                raise SessionStateError("no phase is left to run")
            self._running_phase = phase
        try:
            return self._run(Phase(phase))
        finally:
            self._running_phase = None

    def _run(self, phase: Phase) -> PhaseRecord:
        g = self.settings.grasp
        now = self.adapter.state().time_s
        record = PhaseRecord(
            session_id=self.session.id,
            seq=len(self.phases),
            phase=phase,
            attempt=1 + sum(p.phase == phase for p in self.phases),
            started_robot_s=now,
            started_wall_s=time.time(),
            inputs=self._inputs(),
        )
        self.phases.append(record)
        if self.store is not None:
            self.store.begin_phase(record)
        self._emit(record)
        self._event("phase_started", phase)

        def observe(item: dict[str, Any]) -> None:
            look = item.get("look")
            if isinstance(look, LookRecord):
                self._emit(look)  # typed, for the listeners that draw and publish it
            item = jsonable(item)
            record.observations.append(item)
            self._event("observation", phase, item)

        def command(item: dict[str, Any]) -> None:
            record.commands.append(item)
            self._event("command", phase, item)

        ctx = PhaseContext(
            adapter=RecordingAdapter(self.adapter, command, self._map_reflexes),  # type: ignore[arg-type]
            perceiver=self.perceiver,
            kinematics=self.kinematics,
            model=self.model,
            settings=self.settings,
            plan=self.plan,
            observe=observe,
            keep_frame=lambda name, frame: self._keep_frame(phase, name, frame),
            approve=self._approve,
            started_robot_s=now,
        )
        if now - self._started_robot_s > g.session_timeout_s:
            cause, message = FailureCause.TIMEOUT, f"the session ran past {g.session_timeout_s:.0f} s of robot time"
        elif self._stop_requested.is_set():
            cause, message = self._stop_why
        else:
            if phase == Phase.REACH:
                self.plan.grasp_attempts += 1
            cause, message = run_guarded(lambda: PHASE_BODIES[phase](ctx))
        if cause == FailureCause.STOPPED_BY_OPERATOR and self._stop_requested.is_set():
            cause, message = self._stop_why[0], f"{self._stop_why[1]} ({message})"  # the stop's own reason
        next_phase = self._following(phase) if cause is None else self._recover(ctx, phase, cause)
        record.ended_robot_s = self._robot_time()
        record.ended_wall_s = time.time()
        record.outcome = PhaseOutcome.SUCCEEDED if cause is None else PhaseOutcome.FAILED
        record.cause, record.message = cause, message
        if self.store is not None:
            self.store.end_phase(record)
        self._emit(record)
        self._event("phase_ended", phase, {"outcome": record.outcome.value, "cause": cause, "message": message})
        snapshot = self.map_snapshot()  # what the phase's looks mapped
        self.maps_after[phase] = snapshot
        self._event("map", phase, snapshot.model_dump(mode="json"))
        self.next_phase = next_phase
        if cause is None and next_phase is None:
            self._finish(SessionStatus.SUCCEEDED, None, "lifted")
        elif cause is not None and next_phase is None:
            stopped = cause in (FailureCause.STOPPED_BY_OPERATOR, FailureCause.LINK_LOST)
            status = SessionStatus.STOPPED if stopped else SessionStatus.FAILED
            self._finish(status, cause, f"{phase.value}: {message}")
        return record

    def _following(self, phase: Phase) -> Phase | None:
        index = PHASE_ORDER.index(phase)
        return PHASE_ORDER[index + 1] if index + 1 < len(PHASE_ORDER) else None

    def _recover(self, ctx: PhaseContext, phase: Phase, cause: FailureCause) -> Phase | None:
        """What to do after a failure: search again, back off and retry the grasp, or end the session."""
        g = self.settings.grasp
        if cause in ENDING_CAUSES:
            return None
        searched_again = cause == FailureCause.TEXT_NOT_FOUND or (
            cause == FailureCause.LOST_TARGET and phase in (Phase.APPROACH, Phase.REFINE, Phase.SEARCH)
        )
        if searched_again:
            if self.plan.searches < g.max_searches:
                return Phase.SEARCH
            return None
        blocked_arm = phase == Phase.REACH and cause == FailureCause.COLLISION_BLOCKED
        retry_grasp = blocked_arm or (
            (phase == Phase.REACH and cause in (FailureCause.IK_FAILED, FailureCause.UNREACHABLE))
            or cause in (FailureCause.GRASP_MISSED, FailureCause.DROPPED)
        )
        if retry_grasp and self.plan.grasp_attempts < g.max_grasp_attempts:
            if blocked_arm and g.switch_hand_when_blocked:
                # Something beside the target is in this arm's way: the other hand comes from the other side.
                self.plan.hand = "left" if self.plan.hand == "right" else "right"
                ctx.observe({"recovery": f"switching to the {self.plan.hand} hand"})
            back_off = g.backoff_after_failed_reach_m if phase == Phase.REACH else g.backoff_after_miss_m
            recovery_cause, message = run_guarded(lambda: recover_arm(ctx, back_off))
            if recovery_cause is not None:
                ctx.observe({"recovery_failed": message})
                return None
            ctx.observe({"recovery": f"arm back, {back_off * 100:.0f} cm back; refining again"})
            return Phase.REFINE
        return None

    def _finish(self, status: SessionStatus, cause: FailureCause | None, message: str) -> None:
        with self._lock:
            if self.finished:
                return
            self.session.status = status
            self.session.cause = cause
            self.session.message = message
            self.session.ended_wall_s = time.time()
            self.session.robot_time_s = self._robot_time() - self._started_robot_s
            self.next_phase = None
        if self.store is not None:
            self.store.update_session(self.session)
        self._emit(self.session)
        self._event("session_ended", data={"status": status.value, "cause": cause, "message": message})

    # -- operator controls (any thread) -------------------------------------------------

    def stop(
        self, cause: FailureCause = FailureCause.STOPPED_BY_OPERATOR, message: str = "stopped by the operator"
    ) -> None:
        """Stop the robot now (latched in the adapter) and end the session as stopped, for `cause`: the
        operator's stop, or the link watchdog's (`link_lost`, recorded as its own event)."""
        if not self._stop_requested.is_set():
            self._stop_why = (cause, message)
        self._stop_requested.set()
        self.adapter.stop()
        if cause == FailureCause.STOPPED_BY_OPERATOR:
            self._event("operator", data={"action": "stop"})
        else:
            self._event(cause.value, data={"message": message})
        if self._running_phase is None:
            self._finish(SessionStatus.STOPPED, *self._stop_why)

    @property
    def paused(self) -> bool:
        return self._paused.is_set()

    def pause(self) -> None:
        """Autonomous runs hold before the next phase (the current one finishes)."""
        self._paused.set()
        self._event("operator", data={"action": "pause"})

    def resume(self) -> None:
        self._paused.clear()
        self._event("operator", data={"action": "resume"})

    def take_over(self) -> None:
        """Switch to step-through: the autonomous run returns after the current phase."""
        self.session.mode = RunMode.STEP
        self._event("operator", data={"action": "take_over"})
        if self.store is not None:
            self.store.update_session(self.session)

    def go_autonomous(self) -> None:
        """Switch to autonomous: recorded like a takeover, so the store says how the session was run."""
        self.session.mode = RunMode.AUTONOMOUS
        self._event("operator", data={"action": "autonomous"})
        if self.store is not None:
            self.store.update_session(self.session)
        self._emit(self.session)

    def approve_preview(self, approved: bool = True) -> None:
        with self._lock:
            if self.pending_preview is None:
                raise SessionStateError("no reach preview is waiting for approval")
            self.pending_preview = None  # answered: the same preview is not asked about twice
            self._approval = bool(approved)
        self._event("operator", data={"action": "approve" if approved else "reject"})

    def set_target_point(self, point_base_m: Any) -> np.ndarray:
        """An operator's 3D target in the current base frame; rejected when it is behind the robot or far out."""
        point = checked_target(point_base_m)
        self.perceiver.set_operator_point(point)
        self.plan.declared_mass_kg = None  # a new target: what was said of the last one is not said of it
        self._event("operator", data={"action": "target", "point_base_m": point.round(4).tolist()})
        return point

    def declare_target_mass(self, mass_kg: float | None) -> None:
        """What the operator says the target weighs (None: not said); the reach refuses it if the hand cannot
        lift it (`backend/planner/payload.py`)."""
        try:
            mass = checked_declared_mass(mass_kg)
        except ValueError as error:
            raise TargetRejected(str(error)) from None
        self.plan.declared_mass_kg = mass
        if mass is not None:
            self._event("operator", data={"action": "target_mass", "mass_kg": mass})

    def _map_reflexes(self, events: list[ReflexEvent]) -> None:
        """What the robot's reflexes stopped for is an obstacle: on the map, where the robot now stands."""
        T_odom_base = self.adapter.state().base_odometry.T_odom_base()
        for event in events:
            point = np.asarray(event.obstacle_xyz, dtype=float)
            if np.all(np.isfinite(point)) and np.any(point != 0.0):  # (0, 0, 0): the event named no point
                source = "security distance" if event.kind == "MoveFailed" else "arm protection"
                self.perceiver.world_map.add_obstacle(apply(T_odom_base, point)[:2], source, event.time_s)

    def map_snapshot(self) -> MapSnapshot:
        """The world map now: what this session's looks have seen."""
        return self.perceiver.world_map.snapshot()

    def set_target_mapped(self, object_id: int) -> np.ndarray:
        """An operator's pick of a mapped object: the target is where the map has it."""
        world = self.perceiver.world_map
        try:
            point_odom = world.position_of(object_id)
        except MapError as error:
            raise TargetRejected(str(error)) from None
        odometry = self.adapter.state().base_odometry
        chosen = self.set_target_point(apply(invert(odometry.T_odom_base()), point_odom))
        world.set_target(object_id)
        return chosen

    def set_target_pixel(self, camera: str, pixel: tuple[float, float]) -> np.ndarray:
        """An operator's click on a fresh frame of `camera`: the object under it, placed in 3D."""
        frame = self.perceiver.capture(camera)
        height, width = frame.image_rgb.shape[:2]
        u, v = pixel
        if not (np.isfinite(u) and np.isfinite(v) and 0 <= u < width and 0 <= v < height):
            raise TargetRejected(f"pixel {pixel} is outside the {width}x{height} {camera} image")
        pixel = (float(u), float(v))
        g = self.settings.grasp
        for _ in range(g.click_cut_off_tries):
            try:
                clicked = self.perceiver.click_object(frame, pixel)
                if clicked is not None:
                    return self._clicked_object(clicked, camera, pixel)
                point = self.perceiver.point_from_pixel(frame, pixel)
                break
            except ObjectCutOff:
                # Centre the head on what was clicked, so that the object's foot comes into view.
                along = frame.point_base(pixel, g.click_look_distance_m)
                yaw, pitch = aim_head(self.model, self.adapter.state().joints_rad, camera, along)
                self.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], g.click_look_head_move_s)
                frame = self.perceiver.capture(camera)
                pixel = frame.image_px(along)
        else:
            raise TargetRejected("the object under that pixel stays cut off by the image's edge: pick its foot")
        return self.set_target_point(point)

    def _clicked_object(self, point: np.ndarray, camera: str, pixel: tuple[float, float]) -> np.ndarray:
        """The clicked object is the target now: the search measures it, the phases track it by its looks."""
        try:
            checked = checked_target(point)
        except TargetRejected:
            self.perceiver.clicked = None
            self.perceiver.reset_track()
            raise
        self.plan.declared_mass_kg = None
        self._event(
            "operator",
            data={
                "action": "target_clicked",
                "camera": camera,
                "pixel": [round(v, 1) for v in pixel],
                "point_base_m": checked.round(4).tolist(),
            },
        )
        return checked

    # -- the plan view -------------------------------------------------------------------------

    def plan_info(self, grasp: GraspSettings | None = None) -> PlanInfo:
        """What the session is doing and means to do, for the page and the bus: its phases, the target, the
        reach preview and the base's planned way in. `grasp`: the [grasp] settings to draw the way in with
        (the session's own unless told)."""
        try:  # the target in the base frame needs the robot's pose now: a robot that does not answer has none
            target = self.perceiver.target_in_base() if self.adapter is not None else None
        except RobotError:
            target = None
        preview = self.pending_preview or self.plan.reach
        return PlanInfo(
            session_id=self.session.id,
            status=self.session.status.value,
            mode=self.session.mode,
            target=self.session.target,
            target_source=self._target_source(),
            running_phase=self.running_phase,
            next_phase=self.next_phase,
            target_base_m=None if target is None else [round(float(v), 4) for v in target],
            target_uncertainty_m=self.perceiver.target_uncertainty_m() if target is not None else None,
            hand=self.plan.hand,
            preview_pending=self.pending_preview is not None,
            preview=None if preview is None else preview.preview(),
            phases=list(self.phases),
            base_path_base_m=self._planned_path(target, grasp or self.settings.grasp),
        )

    def _planned_path(self, target: np.ndarray | None, g: GraspSettings) -> list[list[float]]:
        """Where the base means to go while the approach or refine lies ahead; nothing once it stands (or while
        the robot does not answer)."""
        phase = self.running_phase or self.next_phase
        if target is None or phase not in (Phase.SEARCH, Phase.APPROACH, Phase.REFINE):
            return []
        heading = 0.0
        if self.plan.edge_normal_odom is not None:
            try:
                heading = self.adapter.state().base_odometry.theta_rad
            except RobotError:
                return []
        hand = self.plan.hand or choose_hand(target, g.hand)
        wanted, facing, _ = stance_for(hand, g, self.plan.edge_normal_odom, self.plan.edge_inside_m, heading)
        standoff = g.approach_standoff_m if phase in (Phase.SEARCH, Phase.APPROACH) else None
        path = planned_base_path(target, wanted, facing, standoff, g.standoff_reached_m)
        return [[round(x, 4), round(y, 4)] for x, y in path]

    # -- internals ----------------------------------------------------------------------------

    def _approve(self, preview: ReachPlan) -> bool:
        if self.session.mode == RunMode.AUTONOMOUS and self.settings.grasp.auto_approve_preview:
            return True
        self._approval = None
        self.pending_preview = preview
        self._event("preview", Phase.REACH, preview.preview().model_dump(mode="json"))
        try:
            while self._approval is None:
                if self._stop_requested.is_set():
                    raise PhaseFailure(FailureCause.STOPPED_BY_OPERATOR, "stopped while the preview waited")
                time.sleep(APPROVAL_POLL_S)
            return self._approval
        finally:
            self.pending_preview = None

    def _target_source(self) -> str:
        """What the target is: an operator's point, an object clicked (tracked by its looks), or the class."""
        if self.perceiver.operator_point_odom is not None:
            return "operator"
        return "click" if self.perceiver.clicked is not None else "detector"

    def _inputs(self) -> dict[str, Any]:
        target = self.perceiver.target_in_base()
        return jsonable(
            {
                "target_base_m": None if target is None else target.round(4),
                "target_uncertainty_m": self.perceiver.target_uncertainty_m() if target is not None else None,
                "target_source": self._target_source(),
                "hand": self.plan.hand,
                "grasp_attempts": self.plan.grasp_attempts,
                "searches": self.plan.searches,
                "base_odometry": self.adapter.state().base_odometry,
            }
        )

    def _keep_frame(self, phase: Phase, name: str, frame: Any) -> None:
        if self.store is None or not self.settings.grasp.keep_frames:
            return
        path = self.store.save_frame(
            self.session.id, f"{phase.value}-{name}-{frame.camera}", frame.image_rgb, frame.capture_time_s, phase=phase
        )
        # The store logged the frame itself; listeners (the app, the bus) hear of it too.
        self._emit(
            SessionEvent(
                session_id=self.session.id,
                wall_time_s=time.time(),
                robot_time_s=frame.capture_time_s,
                kind="frame",
                phase=phase,
                data={"path": str(path), "camera": frame.camera, "name": name},
            )
        )

    def _robot_time(self) -> float:
        try:
            return self.adapter.state().time_s
        except PepperGraspError:  # a dropped link: the last time known
            return self._started_robot_s + (self.session.robot_time_s or 0.0)

    def _event(self, kind: str, phase: Phase | None = None, data: dict[str, Any] | None = None) -> None:
        try:
            robot_time = self.adapter.state().time_s
        except PepperGraspError:
            robot_time = None
        event = SessionEvent(
            session_id=self.session.id,
            wall_time_s=time.time(),
            robot_time_s=robot_time,
            kind=kind,
            phase=phase,
            data=jsonable(data or {}),
        )
        if self.store is not None:
            self.store.add_event(event)
        self._emit(event)

    def _emit(self, item: SessionRecord | PhaseRecord | SessionEvent) -> None:
        for listener in self.listeners:
            listener(item)
