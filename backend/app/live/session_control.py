"""The grasp session: at most one at a time, its phases run on a worker thread, its news on the feed.

`SessionControl` starts a session's machine (`backend.planner.machine`), runs it autonomously or a phase at
a time on the `grasp-session` worker, takes the operator's session controls (pause, resume, take over, go
autonomous, approve the reach preview, pick a target), and turns what the machine hands its listeners into
the feed's messages: records, events, the map, depth estimates, and the plan view after each.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable
from typing import Any

from backend.app.live.feed import Fault, Feed, Topic
from backend.app.live.robot_link import RobotLink
from backend.app.schemas import DepthEstimateInfo
from backend.config import Settings
from backend.errors import (
    AppCommandError,
    DetectorConfigError,
    InvalidRequestError,
    PepperGraspError,
    SessionStateError,
)
from backend.mapping.world_map import MapSnapshot
from backend.perception.factory import resolve_target_label
from backend.perception.object_query import ObjectQuery
from backend.planner.machine import GraspMachine
from backend.planner.records import (
    LookRecord,
    Phase,
    PhaseRecord,
    PlanInfo,
    RunMode,
    SessionEvent,
    SessionRecord,
)

log = logging.getLogger(__name__)


class SessionControl:
    def __init__(self, settings: Callable[[], Settings], feed: Feed, link: RobotLink, store: Any | None) -> None:
        self._settings = settings
        self.feed = feed
        self.link = link
        self.store = store
        self.machine: GraspMachine | None = None
        self.worker: threading.Thread | None = None
        self.last_sighting: LookRecord | None = None  # the planner's newest look: its boxes go on fresh frames
        self.unattended = False  # the running session was started to run with nobody holding control
        self._lock = threading.RLock()

    def close(self) -> None:
        """Stop a running session (`join` waits for its worker)."""
        if self.machine is not None and not self.machine.finished:
            try:
                self.machine.stop()
            except PepperGraspError:
                pass

    def join(self) -> None:
        if self.worker is not None:
            self.worker.join(timeout=5.0)

    # -- the plan view, and the machine's news -------------------------------------------------

    def plan(self) -> PlanInfo:
        machine = self.machine
        return PlanInfo() if machine is None else machine.plan_info(self._settings().grasp)

    def publish_plan(self) -> None:
        self.feed.publish(Topic.PLAN, self.plan())

    def on_machine(self, item: SessionRecord | PhaseRecord | SessionEvent | LookRecord) -> None:
        """The machine's listener: what it hands over, on the feed, then the plan it changed."""
        if isinstance(item, LookRecord):
            self.last_sighting = item
            estimate = DepthEstimateInfo.of_look(item)
            if estimate is not None:
                self.feed.publish(Topic.DEPTH, estimate)
            return
        if isinstance(item, SessionEvent):
            self.feed.publish(Topic.EVENT, item)
            if item.kind == "map":
                self.feed.publish(Topic.MAP, MapSnapshot.model_validate(item.data))
        elif isinstance(item, SessionRecord):
            self.feed.publish(Topic.SESSION, item)
        else:
            self.feed.publish(Topic.PHASE, item)
        self.publish_plan()

    # -- guards --------------------------------------------------------------------------------

    def busy(self) -> bool:
        """A phase (or an autonomous run) is on the worker, moving the robot."""
        return self.worker is not None and self.worker.is_alive()

    def require_idle(self, what: str) -> None:
        if self.busy():
            raise AppCommandError(f"a grasp phase is moving the robot: {what} waits until it ends (or stop)")

    def require_machine(self) -> GraspMachine:
        if self.machine is None:
            raise AppCommandError("no session: start one first")
        return self.machine

    # -- starting and stepping -------------------------------------------------------------------

    def start_session(
        self,
        mode: RunMode,
        unattended: bool = False,
        target_label: str | None = None,
        target_text: str | None = None,
    ) -> SessionRecord:
        """`unattended`: an autonomous session that goes on with nobody holding control (else it pauses after
        `[app] unattended_pause_s` without a controller: see `robot_watch`). `target_label`: the class to fetch
        (the detector's label map, any case); `target_text`: the text printed on it; None: the configured ones."""
        self.link.require_awake()
        link = self.link
        try:  # the operator's words, not the server's configuration
            if target_label is not None:
                resolve_target_label(self._settings().perception, target_label)
            if target_text is not None:
                ObjectQuery(label=None, text=target_text)
        except DetectorConfigError as error:
            raise InvalidRequestError(str(error)) from None
        with self._lock:
            if self.machine is not None and not self.machine.finished:
                raise AppCommandError(f"session {self.machine.session.id} is still running: stop it first")
            machine = GraspMachine.create(
                link.adapter,
                self._settings(),
                self.store,
                truth=link.truth,
                target_label=target_label,
                target_text=target_text,
                mode=mode,
                robot_name=link.robot if "://" not in link.robot else link.robot.split("@")[-1],
                scenario=link.scenario,
                trial=link.trial,
                listeners=(self.on_machine,),
            )
            machine.start()
            self.machine = machine
            self.unattended = unattended
        if mode == RunMode.AUTONOMOUS:
            self._spawn(machine.run)
        self.publish_plan()
        return machine.session

    def run_phase(self, phase: Phase | None) -> Phase:
        machine = self.require_machine()
        with self._lock:
            if self.busy():
                raise AppCommandError("a phase is running: wait for it, or stop")
            chosen = phase or machine.next_phase
            if chosen is None:
                raise AppCommandError("no phase is left to run in this session")
            self.link.require_awake()
            self._spawn(lambda: machine.run_phase(chosen))
        return chosen

    def _spawn(self, body: Callable[[], Any]) -> None:
        def guarded() -> None:
            try:
                body()
            except SessionStateError as error:
                self.feed.publish(Topic.FAULT, Fault(str(error)))
            except Exception as error:  # the page hears of it; the server keeps serving
                log.exception("session worker failed")
                self.feed.publish(Topic.FAULT, Fault(f"{type(error).__name__}: {error}"))
            finally:  # the phase is over: the plan says so (no machine event follows its end)
                with contextlib.suppress(Exception):
                    self.publish_plan()

        self.worker = threading.Thread(target=guarded, name="grasp-session", daemon=True)
        self.worker.start()

    # -- the operator's session controls ------------------------------------------------------------

    def pause(self) -> None:
        self.require_machine().pause()

    def resume(self) -> None:
        machine = self.require_machine()
        self.link.require_awake()
        machine.resume()

    def take_over(self) -> None:
        self.require_machine().take_over()

    def continue_autonomously(self) -> None:
        machine = self.require_machine()
        if machine.finished:
            raise AppCommandError("the session has ended")
        with self._lock:
            if self.busy():
                raise AppCommandError("a phase is running: wait for it")
            self.link.require_awake()
            machine.go_autonomous()
            self._spawn(machine.run)

    def approve(self, approved: bool) -> None:
        self.require_machine().approve_preview(approved)

    def set_target_point(self, point: tuple[float, float, float]) -> list[float]:
        return [float(v) for v in self.require_machine().set_target_point(point)]

    def world_map(self) -> MapSnapshot:
        """The session's world map (empty before the first session)."""
        return MapSnapshot(time_s=0.0) if self.machine is None else self.machine.map_snapshot()

    def set_target_mapped(self, object_id: int) -> list[float]:
        return [float(v) for v in self.require_machine().set_target_mapped(object_id)]

    def set_target_pixel(self, camera: str, pixel: tuple[float, float]) -> list[float]:
        machine = self.require_machine()
        if self.busy():
            raise AppCommandError("a phase is running: pick the target between phases")
        return [float(v) for v in machine.set_target_pixel(camera, pixel)]


__all__ = ["SessionControl"]
