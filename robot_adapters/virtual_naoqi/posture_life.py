"""ALRobotPosture and ALAutonomousLife backed by the simulated Pepper: the named postures, and Autonomous
Life's states (disabling it rests the robot)."""

from __future__ import annotations

from typing import Any

from backend.errors import NaoqiCallError
from robot_adapters.interface import RobotAdapter
from robot_adapters.postures import POSTURES
from robot_adapters.qi_runtime import load_qi
from robot_adapters.virtual_naoqi.arguments import _fraction, _guard, _string

qi = load_qi()


class ALRobotPosture:
    def __init__(self, robot: RobotAdapter) -> None:
        self._robot = robot
        self._posture = "StandInit"

    @qi.bind(qi.Bool, (qi.String, qi.Float))
    def goToPosture(self, postureName: Any, maxSpeedFraction: Any) -> bool:
        method = "ALRobotPosture.goToPosture"
        name = _string(method, "postureName", postureName)
        fraction = _fraction(method, maxSpeedFraction)
        if name not in self.getPostureList():
            raise NaoqiCallError(f"{method}: unknown posture {name!r}; use one of {', '.join(self.getPostureList())}")
        result = _guard(method, lambda: self._robot.go_to_posture(name, fraction))
        if result.completed:
            self._posture = name
        return bool(result.completed)

    @qi.bind(qi.String, ())
    def getPosture(self) -> str:
        return self._posture

    @qi.bind(qi.List(qi.String), ())
    def getPostureList(self) -> list[str]:
        return [name for name in POSTURES if name != "Rest"]


class ALAutonomousLife:
    """Autonomous Life: a robot boots "solitary"; disabling it leaves the robot in rest (NAOqi's
    ALAutonomousLife docs: "disabled" sets the robot to rest), and only wakeUp stands it up again."""

    STATES = ("disabled", "solitary", "interactive", "safeguard")

    def __init__(self, robot: RobotAdapter) -> None:
        self._robot = robot
        self._state = "solitary"

    @qi.bind(qi.Void, (qi.String,))
    def setState(self, state: Any) -> None:
        method = "ALAutonomousLife.setState"
        value = _string(method, "state", state)
        if value not in self.STATES:
            raise NaoqiCallError(f"{method}: unknown state {value!r}; use {', '.join(self.STATES)}")
        if value == "disabled" and self._state != "disabled":
            _guard(method, self._robot.rest)
        self._state = value

    @qi.bind(qi.String, ())
    def getState(self) -> str:
        return self._state
