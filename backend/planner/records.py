"""What a grasp session records: one schema for the session store, the API and the state bus.

A session is a sequence of phase records; each says what the phase was given, what it saw, what it
commanded (as the robot adapter reported it sent), and how it ended. Events are the finer, timestamped
log (frames kept, operator actions, notes). Everything here is JSON-safe.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class Phase(enum.StrEnum):
    SEARCH = "search"
    APPROACH = "approach"
    REFINE = "refine"
    REACH = "reach"
    GRASP = "grasp"
    VERIFY = "verify"
    LIFT = "lift"


PHASE_ORDER: tuple[Phase, ...] = tuple(Phase)


class FailureCause(enum.StrEnum):
    NOT_FOUND = "not_found"
    LOST_TARGET = "lost_target"
    UNREACHABLE = "unreachable"
    IK_FAILED = "ik_failed"
    COLLISION_BLOCKED = "collision_blocked"
    GRASP_MISSED = "grasp_missed"
    DROPPED = "dropped"
    TIMEOUT = "timeout"
    STOPPED_BY_OPERATOR = "stopped_by_operator"
    LINK_LOST = "link_lost"  # the link to the robot, or the robot's to the site's router, dropped
    ROBOT_FAULT = "robot_fault"
    TIPPED = "tipped"  # the robot tipped over: its centre of mass left the wheels' support
    TOO_HEAVY = "too_heavy"  # the target weighs more than the hand lifts: refused before the reach
    HATCH_OPEN = "hatch_open"  # the charging hatch is open: NAOqi refuses to drive
    LOW_BATTERY = "low_battery"  # a move stopped with the battery nearly empty
    TEXT_NOT_FOUND = "text_not_found"  # no object of the class seen close up bore the text asked for


class PhaseOutcome(enum.StrEnum):
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    SKIPPED = "skipped"  # by the operator


class SessionStatus(enum.StrEnum):
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    STOPPED = "stopped"  # by the operator
    INTERRUPTED = "interrupted"  # the process ended while it ran


class RunMode(enum.StrEnum):
    AUTONOMOUS = "autonomous"
    STEP = "step"  # the operator starts each phase


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PhaseRecord(_Record):
    session_id: str
    seq: int = Field(ge=0)  # order within the session, retries included
    phase: Phase
    attempt: int = Field(1, ge=1)  # 2 on the first retry of this phase
    started_robot_s: float
    ended_robot_s: float | None = None
    started_wall_s: float
    ended_wall_s: float | None = None
    outcome: PhaseOutcome | None = None  # None while it runs
    cause: FailureCause | None = None
    message: str = ""
    inputs: dict[str, Any] = Field(default_factory=dict)
    observations: list[dict[str, Any]] = Field(default_factory=list)
    commands: list[dict[str, Any]] = Field(default_factory=list)


class BoxRecord(_Record):
    """A detector's box as a look recorded it (corner-based image points)."""

    label: str | None = None
    score: float
    box_xyxy_px: list[float]


class EstimateRecord(_Record):
    """A look's depth estimate of the target."""

    point_base_m: tuple[float, float, float]  # the object's axis point, in the base frame at capture time
    distance_m: float  # from the camera, along the ray
    uncertainty_m: float  # one standard deviation, along the ray
    method: str  # the estimator: "fused", "two-view", "depth-anything-v2"...
    support_height_m: float | None = None  # the plane it stands on, when the estimator measured one


class LookRecord(_Record):
    """One look of the planner's: what it saw in a frame and what it measured. Phases record it in their
    observations; the machine hands it to its listeners as it is (the app draws its boxes, the bus sends
    its estimate)."""

    camera: str
    capture_time_s: float
    detections: list[BoxRecord] = Field(default_factory=list)  # the best 12
    target: BoxRecord | None = None  # the box taken for the target
    estimate: EstimateRecord | None = None
    depth_error: str | None = None  # why no estimate (or why the track refused it), when there is a target
    track_gap_m: float | None = None  # how far the estimate landed from the target's track before this look


class IkSolutionRecord(_Record):
    reached: bool
    residual_m: float
    joints_rad: dict[str, float]
    # The centre of mass (robot + held object) in the base frame, and how far inside the wheels it stays.
    com_base_m: list[float] | None = None
    com_margin_m: float | None = None


class ReachPreview(_Record):
    """The reach's IK preview, shown to the operator before anything moves."""

    hand: str
    target_base_m: list[float]
    pregrasp: IkSolutionRecord
    grasp: IkSolutionRecord
    lift: IkSolutionRecord
    com_margin_required_m: float | None = None  # [ik] com_margin_m when the balance is constrained


class SessionEvent(_Record):
    session_id: str
    wall_time_s: float
    robot_time_s: float | None = None
    kind: str  # session_started, phase_started, phase_ended, map, frame, operator, note, session_ended
    phase: Phase | None = None
    data: dict[str, Any] = Field(default_factory=dict)


class SessionTarget(_Record):
    """What a session fetches: a class of the detector's label map, spelt as the map spells it, and the text
    printed on it, where one was asked for ("Box" that says "Ibuprofen")."""

    label: str
    text: str | None = None


class SessionRecord(_Record):
    id: str
    started_wall_s: float
    ended_wall_s: float | None = None
    mode: RunMode
    robot: str  # "sim", "virtual", or the NAOqi URL without credentials
    scenario: str | None = None
    seed: int | None = None
    trial: int | None = None
    parameters: dict[str, Any] = Field(default_factory=dict)  # the [grasp] settings it ran with
    status: SessionStatus = SessionStatus.RUNNING
    cause: FailureCause | None = None
    message: str = ""
    robot_time_s: float | None = None  # from start to the end (lifted, on success)
    frames_dir: str | None = None  # where its key frames are, relative to the store's folder
    target: SessionTarget | None = None  # None in sessions recorded before targets were named (bottles)


class PlanInfo(_Record):
    """What the planner is doing and means to do: for the page and bus listeners."""

    session_id: str | None = None
    status: str | None = None
    mode: RunMode | None = None
    target: SessionTarget | None = None
    # What stands for the target now: "detector" (its class), "click" (the object clicked, tracked by its
    # looks) or "operator" (a point the operator gave).
    target_source: str | None = None
    running_phase: Phase | None = None
    next_phase: Phase | None = None
    target_base_m: list[float] | None = None
    target_uncertainty_m: float | None = None
    hand: str | None = None
    preview_pending: bool = False
    preview: ReachPreview | None = None  # the reach preview: hand, target, IK joint solutions
    phases: list[PhaseRecord] = Field(default_factory=list)
    # The base's planned way in, (x, y) waypoints in the base frame now: here, the stand-off, the stance.
    base_path_base_m: list[list[float]] = Field(default_factory=list)


def jsonable(value: Any) -> Any:
    """Dataclasses, numpy values, tuples and enums as plain JSON values; non-finite floats as None."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value
