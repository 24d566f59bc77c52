"""What every phase works with: the robot (commands recorded as sent), the perceiver, IK, settings, and the plan.

A phase ends by returning (success) or by raising `PhaseFailure` with a cause from the fixed list.
Robot errors are turned into causes here, in one place: a stop latched by the operator is
`stopped_by_operator`, a robot that does not answer in time `timeout`, anything else the robot
raises `robot_fault`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from backend.config import Settings
from backend.errors import (
    KinematicsError,
    PhaseFailure,
    RobotConnectionError,
    RobotError,
    RobotStoppedError,
    RobotTimeoutError,
    RobotTippedError,
)
from backend.kinematics.ik import Kinematics
from backend.kinematics.ik_problem import IkResult
from backend.kinematics.urdf_model import RobotModel
from backend.planner.perceiver import Perceiver, Sighting
from backend.planner.records import FailureCause, IkSolutionRecord, ReachPreview, jsonable
from robot_adapters.interface import ReflexEvent, RobotAdapter

log = logging.getLogger(__name__)

RECORDED_COMMANDS = (
    "move_to",
    "move_toward",
    "set_angles",
    "interpolate_angles",
    "open_hand",
    "close_hand",
    "go_to_posture",
    "select_camera",
    "stop",
    "resume",
    "wake_up",
    "rest",
)

# Commands during which NAOqi's collision reflexes may act (the base's security distance, arm clipping).
REFLEX_PRONE_COMMANDS = ("move_to", "move_toward", "set_angles", "interpolate_angles", "go_to_posture")


def cause_of(error: BaseException) -> FailureCause:
    if isinstance(error, RobotStoppedError):
        return FailureCause.STOPPED_BY_OPERATOR
    if isinstance(error, RobotTimeoutError):
        return FailureCause.TIMEOUT
    if isinstance(error, RobotTippedError):
        return FailureCause.TIPPED
    if isinstance(error, RobotConnectionError):
        return FailureCause.LINK_LOST
    return FailureCause.ROBOT_FAULT


class RecordingAdapter:
    """The robot adapter, with every command's returned record (what was actually sent) logged."""

    def __init__(
        self,
        adapter: RobotAdapter,
        log: Callable[[dict[str, Any]], None],
        on_reflexes: Callable[[list[ReflexEvent]], None] | None = None,
    ) -> None:
        self._adapter = adapter
        self._log = log
        self._on_reflexes = on_reflexes
        self.last_reflexes: list[ReflexEvent] = []  # what the robot's safety reflexes did during the last command

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._adapter, name)
        if name not in RECORDED_COMMANDS:
            return attribute

        def recorded(*args: Any, **kwargs: Any) -> Any:
            entry: dict[str, Any] = {"command": name, "args": jsonable(list(args)), **jsonable(kwargs)}
            try:
                result = attribute(*args, **kwargs)
            except Exception as exc:
                self._log({**entry, "error": f"{type(exc).__name__}: {exc}"})
                raise
            self.last_reflexes = self._adapter.reflex_events() if name in REFLEX_PRONE_COMMANDS else []
            reflexes = {"reflexes": jsonable(self.last_reflexes)} if self.last_reflexes else {}
            self._log({**entry, "sent": jsonable(result), **reflexes})
            if self.last_reflexes and self._on_reflexes is not None:
                self._on_reflexes(self.last_reflexes)
            return result

        return recorded


@dataclass
class ReachPlan:
    """The IK preview: the solved postures, shown to the operator before anything moves."""

    hand: str
    target_base_m: list[float]
    pregrasp: IkResult
    grasp: IkResult
    lift: IkResult
    com_margin_required_m: float | None = None

    def preview(self) -> ReachPreview:
        def one(result: IkResult) -> IkSolutionRecord:
            return IkSolutionRecord(
                reached=result.reached,
                residual_m=round(result.residual_m, 5),
                joints_rad={k: round(v, 4) for k, v in result.joints.items()},
                com_base_m=None if result.com_m is None else [round(v, 4) for v in result.com_m],
                com_margin_m=None if result.com_margin_m is None else round(result.com_margin_m, 4),
            )

        return ReachPreview(
            hand=self.hand,
            target_base_m=[round(v, 4) for v in self.target_base_m],
            pregrasp=one(self.pregrasp),
            grasp=one(self.grasp),
            lift=one(self.lift),
            com_margin_required_m=self.com_margin_required_m,
        )


@dataclass
class GraspPlan:
    """State the phases hand on to each other."""

    hand: str | None = None
    reach: ReachPlan | None = None
    searches: int = 0
    grasp_attempts: int = 0
    table_approaches: int = 0
    blocked_at_table: bool = False
    last_sighting: Sighting | None = None
    # The top camera's resolution: the search raises it once it has driven up to a lead (`[grasp]
    # near_search_resolution`), so that small objects a table away get the pixels the detector needs.
    top_resolution: str = "qvga"
    # The front edge of the surface under the target, once measured (odometry frame).
    edge_point_odom: np.ndarray | None = None
    edge_normal_odom: np.ndarray | None = None
    edge_inside_m: float = 0.0
    # After a reach the balance refused (it needed more lean): the stance this much closer to the target.
    stance_closer_m: float = 0.0
    # What the operator said the target weighs (with the target); None: not said, its size decides.
    declared_mass_kg: float | None = None


@dataclass
class PhaseContext:
    adapter: RobotAdapter  # a RecordingAdapter in a running machine
    perceiver: Perceiver
    kinematics: Kinematics
    model: RobotModel
    settings: Settings
    plan: GraspPlan
    observe: Callable[[dict[str, Any]], None] = lambda _: None
    keep_frame: Callable[[str, Any], None] = lambda _name, _frame: None
    # Returns True when the operator approves the reach preview (autonomous runs approve at once).
    approve: Callable[[ReachPlan], bool] = lambda _plan: True
    started_robot_s: float = 0.0
    started_wall_s: float = field(default_factory=time.perf_counter)

    def robot_time_s(self) -> float:
        return self.adapter.state().time_s

    def check_time(self) -> None:
        if self.robot_time_s() - self.started_robot_s > self.settings.grasp.phase_timeout_s:
            raise PhaseFailure(
                FailureCause.TIMEOUT, f"the phase ran past {self.settings.grasp.phase_timeout_s:.0f} s of robot time"
            )

    def target(self) -> np.ndarray:
        point = self.perceiver.target_in_base()
        if point is None:
            raise PhaseFailure(FailureCause.LOST_TARGET, "there is no target: run the search or pick one")
        return point


def run_guarded(body: Callable[[], None]) -> tuple[FailureCause | None, str]:
    """Run a phase body; its failure as (cause, message), robot errors mapped to causes.

    Nothing escapes: an IK refusing its input is ik_failed, anything unforeseen a robot_fault with
    its message (and a logged traceback), so that the session always ends with its record.
    """
    try:
        body()
    except PhaseFailure as failure:
        return failure.cause, failure.message
    except RobotError as error:
        return cause_of(error), f"{type(error).__name__}: {error}"
    except KinematicsError as error:
        return FailureCause.IK_FAILED, f"{type(error).__name__}: {error}"
    except Exception as error:  # noqa: BLE001 - the phase ends, the session record survives
        log.exception("a phase failed unexpectedly")
        return FailureCause.ROBOT_FAULT, f"unexpected {type(error).__name__}: {error}"
    return None, ""
