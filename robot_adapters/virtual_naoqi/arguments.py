"""The argument checks the virtual NAOqi services share, and the joint and chain names they accept.

libqi does not enforce the declared types of a Python service, so every method checks its
arguments the way the robot would refuse them, and raises with a message that
names the method and the problem (it reaches the client as the call's error).
"""

from __future__ import annotations

import math
from typing import Any

from backend.errors import NaoqiCallError, PepperGraspError

CHAINS = {
    "Head": ("HeadYaw", "HeadPitch"),
    "LArm": ("LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll", "LWristYaw", "LHand"),
    "RArm": ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw", "RHand"),
    "Leg": ("HipRoll", "HipPitch", "KneePitch"),
}
BODY = tuple(j for chain in ("Head", "LArm", "RArm", "Leg") for j in CHAINS[chain])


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
