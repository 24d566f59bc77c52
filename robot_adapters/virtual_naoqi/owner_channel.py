"""The virtual Pepper's owner's channel: its own stdin and stdout, which no libqi client (the planner
included) can reach. One line in, one JSON line out (prefixed `OWNER_PREFIX`). The owner asks for the grasp's
outcome by the simulator's truth (`judge`), or does to the robot what a person does to a real one: opens the
charging hatch, presses the chest button, pushes it (`set`, `push`; each handler's doc says what it does).

Each verb is one handler in `HANDLERS`: (pepper, arguments) -> reply; a handler raises ValueError for bad
arguments, answered as {"error": ...}.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from robot_adapters.naoqi_keys import PUSH_RECOVERY_KEY

if TYPE_CHECKING:
    from robot_adapters.virtual_naoqi.server import VirtualPepper

OWNER_PREFIX = "owner: "  # a reply line on the virtual Pepper's stdout
MAX_LINE_CHARS = 256


def _judge(pepper: VirtualPepper, arguments: list[str]) -> dict[str, Any]:
    """The grasp's outcome by the simulator's truth, and where the robot really is."""
    truth = pepper.sim.truth
    odometry = pepper.sim.adapter.state().base_odometry
    return {
        "lifted_m": truth.target_height_above_table_m(),
        "held_by": truth.held_by(),
        "holds_another_object": truth.holds_another_object(),
        "robot_pose_world": truth.robot_pose(),
        "odometry": (odometry.x_m, odometry.y_m, odometry.theta_rad),
    }


def _images(pepper: VirtualPepper, arguments: list[str]) -> dict[str, Any]:
    """How late this robot's images really came: per "resolution/colour space" (as `qvga/yuv422`), the youngest
    image an answer of getImageRemote carried, capture to answer, in seconds."""
    return {"youngest_answer_s": pepper.video.youngest_answers_s()}


def _base(pepper: VirtualPepper, arguments: list[str]) -> dict[str, Any]:
    """Whether the base is moving, by the simulator (not what a client was last told), and where it truly is."""
    return {"moving": pepper.sim.adapter.state().base_moving, "robot_pose_world": pepper.sim.truth.robot_pose()}


def _life(pepper: VirtualPepper, arguments: list[str]) -> dict[str, Any]:
    """`life on`: a chest-button double press (or the tablet) turns Autonomous Life back on, its abilities
    (BasicAwareness...) with it, and the robot wakes up."""
    if arguments != ["on"]:
        raise ValueError("use: life on")
    return {"life": "solitary" if pepper.turn_life_on() else "absent"}


def _set(pepper: VirtualPepper, arguments: list[str]) -> dict[str, Any]:
    """`set hatch open|closed` (the charging hatch), `set battery FRACTION` (its charge, 0 to 1)."""
    conditions = pepper.conditions
    if len(arguments) == 2 and arguments[0] == "hatch" and arguments[1] in ("open", "closed"):
        with conditions.lock:
            conditions.hatch_open = arguments[1] == "open"
        return {"hatch": arguments[1]}
    if len(arguments) == 2 and arguments[0] == "battery":
        try:
            charge = float(arguments[1])
        except ValueError:
            charge = math.nan
        if not 0.0 <= charge <= 1.0:
            raise ValueError(f"the battery's charge must be a fraction within [0, 1], got {arguments[1]!r}")
        with conditions.lock:
            conditions.battery_charge = charge
        return {"battery": charge}
    raise ValueError("use: set hatch open|closed, or set battery FRACTION")


def _push(pepper: VirtualPepper, arguments: list[str]) -> dict[str, Any]:
    """`push`: a person pushes the robot. Push recovery catches it with its wheels and raises
    ALMotion/Safety/PushRecovery, and a running move ends (moveTo answers False: our choice, NAOqi does not say).
    Not with the hatch open or at rest, where the reflex is off (ALMotion docs, Push Recovery)."""
    if arguments:
        raise ValueError("use: push")
    with pepper.conditions.lock:
        hatch_open = pepper.conditions.hatch_open
    if hatch_open or not pepper.sim.adapter.state().awake:
        return {"push_recovery": False}
    pepper.conditions.raise_event(PUSH_RECOVERY_KEY, True)
    pepper.sim.adapter.halt_base()
    return {"push_recovery": True}


def _stand(pepper: VirtualPepper, arguments: list[str]) -> dict[str, Any]:
    """`stand`: a person stands a fallen robot back on its wheels, at rest (its motors off until wakeUp); it
    can then fall again, a new fall."""
    if arguments:
        raise ValueError("use: stand")
    pepper.sim.adapter.stand_up()
    return {"standing": True}


HANDLERS: dict[str, Callable[[VirtualPepper, list[str]], dict[str, Any]]] = {
    "push": _push,
    "stand": _stand,
    "life": _life,
    "set": _set,
    "base": _base,
    "judge": _judge,
    "images": _images,
}


def answer(pepper: VirtualPepper, line: str) -> str | None:
    """The reply line to one line from the owner; None for a blank line."""
    words = line[:MAX_LINE_CHARS].split()
    if not words:
        return None
    handler = HANDLERS.get(words[0])
    if handler is None:
        reply: dict[str, Any] = {"error": f"unknown verb {words[0]!r}; use {', '.join(sorted(HANDLERS))}"}
    else:
        try:
            reply = handler(pepper, words[1:])
        except ValueError as error:
            reply = {"error": str(error)}
    return OWNER_PREFIX + json.dumps(reply)
