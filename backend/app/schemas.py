"""What crosses the operator API and the state bus: one set of pydantic models for both.

Session, phase and event records, and the plan view, are the planner's own (`backend.planner.records`); the rest
are the robot's state, what the cameras and perception produced, and the operator's commands. Every
command is validated here (finite numbers, ranges, known names) before it reaches the robot, so a
malformed request changes nothing.
"""

from __future__ import annotations

import math
import unicodedata
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from backend.app.logins.operator_names import normalise_name
from backend.pepper import HEAD_PITCH_LIMITS_RAD, HEAD_YAW_LIMITS_RAD, CameraName
from backend.planner.payload import MAX_DECLARED_MASS_KG
from backend.planner.records import (
    BoxRecord,
    LookRecord,
    Phase,
    PhaseRecord,
    PlanInfo,
    RunMode,
    SessionEvent,
    SessionRecord,
)

__all__ = [
    "ApproveCommand",
    "ArmCommand",
    "BaseJogCommand",
    "BusAccess",
    "CameraFrameInfo",
    "ConfigUpdate",
    "ControlStatus",
    "DetectionInfo",
    "HandAction",
    "HeadCommand",
    "LoginRequest",
    "LoginReply",
    "PhaseRecord",
    "PhaseRequest",
    "PlanInfo",
    "RobotStateMessage",
    "SessionEvent",
    "SessionRecord",
    "SessionRequest",
    "StopReply",
    "TargetPixelCommand",
    "TargetPointCommand",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RobotStateMessage(_Message):
    time_s: float
    joints_rad: dict[str, float]
    base_odometry: dict[str, float]  # x_m, y_m, theta_rad
    hand_opening: dict[str, float]
    awake: bool
    stopped: bool
    base_moving: bool
    joints_moving: bool
    connected: bool = True
    fault: str | None = None
    camera: str | None = None  # the camera streaming now


class DetectionInfo(_Message):
    label: str
    score: float
    box_xyxy_px: tuple[float, float, float, float]

    @classmethod
    def of_box(cls, box: BoxRecord, label: str | None = None) -> DetectionInfo:
        return cls(label=label or box.label or "", score=box.score, box_xyxy_px=tuple(box.box_xyxy_px))


class DepthEstimateInfo(_Message):
    """The target's measured position from one look: what the bus's `depth` key carries."""

    camera: str
    capture_time_s: float
    method: str  # the depth estimator, e.g. "fused", "two-view", "depth-anything-v2"
    distance_m: float  # from the camera, along the ray
    uncertainty_m: float  # one standard deviation, along the ray
    point_base_m: tuple[float, float, float]  # the object's axis point, base frame at capture time
    support_height_m: float | None = None  # the plane it stands on, when the estimator measured one

    @classmethod
    def of_look(cls, look: LookRecord) -> DepthEstimateInfo | None:
        """The look's estimate, None when it measured nothing."""
        if look.estimate is None:
            return None
        return cls(camera=look.camera, capture_time_s=look.capture_time_s, **look.estimate.model_dump())


class CameraFrameInfo(_Message):
    camera: str
    capture_time_s: float
    width_px: int
    height_px: int
    T_base_camera: list[list[float]]
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    detections: list[DetectionInfo] = Field(default_factory=list)  # from the planner's latest look, if recent
    target: DetectionInfo | None = None
    look_age_s: float | None = None  # how long before this frame the look the boxes come from was taken
    captured_wall_s: float | None = None  # the capture on the server's wall clock (for glass-to-page delays)


class LoginRequest(_Message):
    token: str = Field(min_length=1, max_length=256)
    # Letters, digits, spaces and . @ - _, checked on the NFKC form (fullwidth `Ｃａｒｏｌ` is `Carol`); runs of
    # spaces count as one, and a name of spaces only is none. Look-alikes and mixed scripts: the desk's.
    name: str = Field("operator", min_length=1, max_length=64, pattern=r"^[\w .@-]+$")

    @field_validator("name", mode="before")
    @classmethod
    def _nfkc(cls, name: Any) -> Any:
        return unicodedata.normalize("NFKC", name) if isinstance(name, str) else name

    @field_validator("name")
    @classmethod
    def _named(cls, name: str) -> str:
        name = normalise_name(name)
        if not name:
            raise ValueError("a name is needed: who is operating?")
        return name


class LoginReply(_Message):
    session_token: str  # send as "Authorization: Bearer <session_token>"
    name: str


class TakeControl(BaseModel):
    takeover: bool = False


class ControlStatus(_Message):
    controller: str | None  # the operator holding control, if any
    you: str | None = None
    you_control: bool = False


class SessionRequest(_Message):
    mode: RunMode = RunMode.STEP
    # The class to fetch, from the active detector's label map (`GET /api/targets`), in any case; None: the
    # configured `[perception] target_label`.
    target_label: str | None = Field(None, min_length=1, max_length=100, pattern=r"^[^\x00-\x1f\x7f]+$")
    # The text printed on it ("Ibuprofen"), read on the close looks; None: the configured `[perception]
    # target_text` (none by default: the class alone decides).
    target_text: str | None = Field(None, min_length=1, max_length=200, pattern=r"^[^\x00-\x1f\x7f]+$")
    # An autonomous session that goes on with nobody holding control; else it pauses after
    # `[app] unattended_pause_s` without a controller.
    unattended: bool = False


class TargetClasses(_Message):
    detector: str  # the active detector, `[perception] detector`
    labels: list[str]  # the classes it knows, as its label map spells them: what a session may be asked to fetch
    default: str  # the class a session fetches when none is named (`[perception] target_label`)


class PhaseRequest(_Message):
    phase: Phase | None = None  # None: the next one


class ApproveCommand(_Message):
    approved: bool = True


# What the operator says the target weighs, with any target command: the reach refuses a target heavier than
# the hand lifts ([grasp] max_payload_kg). None: not said (its perceived size decides).
TargetMass = Annotated[float | None, Field(gt=0, le=MAX_DECLARED_MASS_KG, allow_inf_nan=False)]


class TargetPixelCommand(_Message):
    camera: CameraName
    u_px: Finite = Field(ge=0, le=4096)
    v_px: Finite = Field(ge=0, le=4096)
    mass_kg: TargetMass = None


class TargetMappedCommand(_Message):
    object_id: int = Field(ge=1, le=2**31 - 1)
    mass_kg: TargetMass = None


class TargetPointCommand(_Message):
    point_base_m: tuple[Finite, Finite, Finite]
    mass_kg: TargetMass = None


class BaseJogCommand(_Message):
    """A velocity for the base, robot frame; it lapses unless renewed within the deadman time."""

    vx_mps: Finite = Field(0.0, ge=-0.55, le=0.55)
    vy_mps: Finite = Field(0.0, ge=-0.55, le=0.55)
    wz_rad_s: Finite = Field(0.0, ge=-2.0, le=2.0)


class HeadCommand(_Message):
    yaw_rad: Finite = Field(ge=HEAD_YAW_LIMITS_RAD[0], le=HEAD_YAW_LIMITS_RAD[1])
    pitch_rad: Finite = Field(ge=HEAD_PITCH_LIMITS_RAD[0], le=HEAD_PITCH_LIMITS_RAD[1])
    duration_s: Finite = Field(0.5, gt=0.05, le=5.0)


class ArmCommand(_Message):
    names: list[str] = Field(min_length=1, max_length=12)
    angles_rad: list[Finite] = Field(min_length=1, max_length=12)
    duration_s: Finite = Field(1.0, gt=0.1, le=10.0)

    @field_validator("angles_rad")
    @classmethod
    def _same_length(cls, angles: list[float], info):  # noqa: ANN001 - pydantic's signature
        names = info.data.get("names")
        if names is not None and len(names) != len(angles):
            raise ValueError(f"{len(names)} joint names but {len(angles)} angles")
        if any(not math.isfinite(a) for a in angles):
            raise ValueError("angles must be finite")
        return angles


class HandAction(_Message):
    side: Literal["right", "left"]
    action: Literal["open", "close"]


class ConfigUpdate(_Message):
    """New values for one settings section, validated as the settings file would be."""

    section: Literal["grasp", "perception", "app"]
    values: dict[str, float | int | bool | str | list[float]]


class StopReply(_Message):
    stopped: bool
    latency_s: float  # from the request's arrival to the adapter's stop returning


class BusAccess(_Message):
    """GET /api/bus: how a logged-in operator joins the state bus, as a watcher (subscribe, send commands with
    a session token; nothing it publishes reaches anyone), on a face of the bus of its own. The credentials are
    this login's own, reach this robot's keys only, and stop working when the login ends."""

    key_prefix: str  # every key is under `{key_prefix}/`
    robot_id: str
    endpoints: list[str]  # the listeners of this login's face, to connect to
    user: str
    password: str
    commands: list[str]  # the queryables under `{key_prefix}/cmd/`
    # zenoh's configuration for such a client: `zenoh.Config.from_json5(json.dumps(zenoh_config))`.
    zenoh_config: dict[str, Any]
