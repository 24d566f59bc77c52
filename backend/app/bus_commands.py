"""The operator's commands on the state bus: each by the name after `cmd/`, with the API model its body is
checked with, who may send it, and what it runs on the app's runtime; and the query payload's envelope
`{"session_token": "...", "command": {...}}`. backend/app/bus.py answers them on its faces."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from backend.app.api import bounded_detail
from backend.app.runtime import AppRuntime
from backend.app.schemas import (
    ApproveCommand,
    ArmCommand,
    BaseJogCommand,
    HandAction,
    HeadCommand,
    PhaseRequest,
    PlanInfo,
    SessionRequest,
    StopReply,
    TargetMappedCommand,
    TargetPixelCommand,
    TargetPointCommand,
)
from backend.errors import BusCommandError
from backend.pepper import CAMERAS

MAX_COMMAND_BYTES = 64 * 1024


class Envelope(BaseModel):
    model_config = ConfigDict(extra="forbid")
    session_token: str | None = Field(None, max_length=256)
    command: dict[str, Any] = Field(default_factory=dict)


class Empty(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _CameraChoice(BaseModel):
    model_config = ConfigDict(extra="forbid")
    camera: str


@dataclass(frozen=True)
class Command:
    model: type[BaseModel]
    run: Callable[[AppRuntime, Any], Any]
    needs_control: bool = True
    inline: bool = False  # answered on zenoh's own thread at once: never queued behind a slow command
    by_operator: bool = False  # `run` also takes the operator's name (for the record)
    needs_login: bool = True


def _select_camera(runtime: AppRuntime, body: _CameraChoice) -> dict:
    if body.camera not in CAMERAS:
        raise BusCommandError(422, "camera must be 'top' or 'bottom'")
    runtime.select_camera(body.camera)
    return {"camera": body.camera}


def _then_plan(action: Callable[[AppRuntime], Any]) -> Callable[[AppRuntime, Any], PlanInfo]:
    def run(runtime: AppRuntime, _body: Any) -> PlanInfo:
        action(runtime)
        return runtime.plan()

    return run


def _power(action: str) -> Callable[[AppRuntime, Any, str], Any]:
    def run(runtime: AppRuntime, _body: Any, operator: str) -> Any:
        runtime.wake_up(operator) if action == "wake" else runtime.rest(operator)
        return runtime.latest_state()

    return run


def _release(runtime: AppRuntime, _body: Any) -> dict:
    runtime.release_stop()
    return {"stopped": False}


# The API's commands, by the name after `cmd/`; each replies what its API route returns.
COMMANDS: dict[str, Command] = {
    "jog": Command(BaseJogCommand, lambda r, b: r.jog(b.vx_mps, b.vy_mps, b.wz_rad_s)),
    "head": Command(HeadCommand, lambda r, b: r.head(b.yaw_rad, b.pitch_rad, b.duration_s)),
    "arm": Command(ArmCommand, lambda r, b: r.arm(b.names, b.angles_rad, b.duration_s)),
    "hand": Command(HandAction, lambda r, b: r.hand(b.side, b.action)),
    "camera": Command(_CameraChoice, _select_camera),
    # Anyone on the bus may stop the robot: they all authenticated to reach it, and a stop is always safe.
    "estop": Command(Empty, lambda r, b: StopReply(stopped=True, latency_s=r.estop()), False, True, needs_login=False),
    "release": Command(Empty, _release),
    "wake": Command(Empty, _power("wake"), by_operator=True),  # the robot stands up
    "rest": Command(Empty, _power("rest"), by_operator=True),
    "session": Command(SessionRequest, lambda r, b: r.start_session(b.mode)),
    "phase": Command(PhaseRequest, lambda r, b: {"running": r.run_phase(b.phase).value}),
    "approve": Command(ApproveCommand, lambda r, b: (r.approve(b.approved), r.plan())[1]),
    "target_point": Command(TargetPointCommand, lambda r, b: {"point_base_m": r.set_target_point(b.point_base_m)}),
    "target_mapped": Command(TargetMappedCommand, lambda r, b: {"point_base_m": r.set_target_mapped(b.object_id)}),
    "target_pixel": Command(
        TargetPixelCommand, lambda r, b: {"point_base_m": r.set_target_pixel(b.camera, (b.u_px, b.v_px))}
    ),
    "pause": Command(Empty, _then_plan(lambda r: r.pause())),
    "resume": Command(Empty, _then_plan(lambda r: r.resume_session())),
    "take_over": Command(Empty, _then_plan(lambda r: r.take_over())),
    "autonomous": Command(Empty, _then_plan(lambda r: r.continue_autonomously())),
}


# The API's login and control routes, for a console on another host: they act on the control desk.
DESK_COMMANDS = ("login", "logout", "control", "release_control", "control_status")


def validation_detail(error: ValidationError) -> str:
    # The message only, never the input: it may hold NaN, or a token.
    problems = bounded_detail(
        [f"{'.'.join(str(p) for p in e['loc']) or 'command'}: {e['msg']}" for e in error.errors()]
    )
    return problems or "malformed command"


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def parse_envelope(payload: bytes) -> Envelope:
    """The query's payload as an envelope; a BusCommandError(422) when it is not one."""
    if len(payload) > MAX_COMMAND_BYTES:
        raise BusCommandError(422, f"a command is at most {MAX_COMMAND_BYTES} bytes")
    try:
        data = json.loads(payload.decode("utf-8"), parse_constant=_refuse_constant) if payload else {}
    except (UnicodeDecodeError, ValueError) as error:
        raise BusCommandError(422, f"the payload is not JSON: {error}") from None
    if not isinstance(data, dict):
        raise BusCommandError(422, 'the payload must be a JSON object {"session_token": ..., "command": {...}}')
    try:
        return Envelope.model_validate(data)
    except ValidationError as error:
        raise BusCommandError(422, validation_detail(error)) from None
