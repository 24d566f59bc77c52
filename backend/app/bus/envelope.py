"""The query payload of a command on the state bus, `{"session_token": "...", "command": {...}}`, and how it is
read. The commands themselves are the command table's (`backend.app.commands`); backend/app/bus/state_bus.py answers
them on its faces."""

from __future__ import annotations

import json
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from backend.errors import BusCommandError
from backend.util.bounded_text import bounded_detail

MAX_COMMAND_BYTES = 64 * 1024


class Envelope(BaseModel):
    model_config = ConfigDict(extra="forbid")
    session_token: str | None = Field(None, max_length=256)
    command: dict[str, Any] = Field(default_factory=dict)


# The API's login routes, for a console on another host: the front door, beside the command table's commands.
DESK_COMMANDS = ("login", "logout")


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
