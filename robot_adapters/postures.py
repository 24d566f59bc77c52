"""Named postures, as joint angles in radians (close to NAOqi's ALRobotPosture presets)."""

from __future__ import annotations

from backend.errors import RobotCommandError

_ARMS_DOWN = {
    "RShoulderPitch": 1.56,
    "RShoulderRoll": -0.14,
    "RElbowYaw": 1.22,
    "RElbowRoll": 0.52,
    "RWristYaw": 0.0,
    "LShoulderPitch": 1.56,
    "LShoulderRoll": 0.14,
    "LElbowYaw": -1.22,
    "LElbowRoll": -0.52,
    "LWristYaw": 0.0,
    "HipRoll": 0.0,
    "HipPitch": -0.03,
    "KneePitch": 0.0,
    "HeadYaw": 0.0,
}

POSTURES: dict[str, dict[str, float]] = {
    # Ready to act: head slightly down, hands half open.
    "StandInit": {**_ARMS_DOWN, "HeadPitch": -0.21, "RHand": 0.6, "LHand": 0.6},
    # Idle standing.
    "Stand": {
        **_ARMS_DOWN,
        "HeadPitch": -0.1,
        "RShoulderPitch": 1.58,
        "LShoulderPitch": 1.58,
        "RHand": 0.3,
        "LHand": 0.3,
    },
    # Motors off: leaning forward, head down, arms resting.
    "Rest": {**_ARMS_DOWN, "HeadPitch": 0.6, "HipPitch": -1.0, "KneePitch": 0.5, "RHand": 0.3, "LHand": 0.3},
}


def posture(name: str) -> dict[str, float]:
    try:
        return dict(POSTURES[name])
    except KeyError:
        raise RobotCommandError(
            f"unknown posture {name!r}: use {', '.join(p for p in POSTURES if p != 'Rest')}"
        ) from None
