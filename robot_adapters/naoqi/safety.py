"""What may move the robot and what stops it on its own: the stop latch, the deadman watchdog over motion
that continues by itself (a base velocity, joints still moving), the fault it records, and the end of the
last blocking motion (frames captured before it show the camera moving).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from backend.errors import RobotAsleepError, RobotConnectionError, RobotStoppedError, RobotTippedError
from robot_adapters.naoqi.reflexes import FALLEN_MESSAGE
from robot_adapters.watchdog import CommandWatchdog

if TYPE_CHECKING:
    from robot_adapters.naoqi.connection import NaoqiLink
    from robot_adapters.naoqi.reflexes import ReflexMonitor


class MotionGuard:
    def __init__(
        self, link: NaoqiLink, reflexes: ReflexMonitor, watchdog_timeout_s: float, now: Callable[[], float]
    ) -> None:
        self._link = link
        self._reflexes = reflexes
        self._watchdog_timeout_s = watchdog_timeout_s
        self._now = now
        self.stopped = False  # latched by stop() until resume() or a new connection
        self.fault: str | None = None
        self.watchdog: CommandWatchdog | None = None
        # When the last blocking motion ended (this side's clock): a frame captured before it shows the
        # camera moving, blurred, and at a pose the polled history only approximates.
        self.still_since = -math.inf

    def start_watchdog(self) -> None:
        if self.watchdog is None:
            self.watchdog = CommandWatchdog(self._watchdog_timeout_s, self._on_watchdog, "naoqi-watchdog")

    def close_watchdog(self) -> None:
        if self.watchdog is not None:
            self.watchdog.close()
            self.watchdog = None

    def renew(self) -> None:
        if self.watchdog is not None:
            self.watchdog.renew()

    def require_motion_allowed(self) -> None:
        self._link.require()
        if not self._link.connected:
            raise RobotConnectionError(f"not connected to {self._link.url}; call connect()")
        if self.stopped:
            raise RobotStoppedError("the robot is stopped; call resume() before moving it")
        if self._reflexes.has_fallen():
            raise RobotTippedError(FALLEN_MESSAGE)
        if not self._link.call("ALMotion", "robotIsWakeUp"):
            raise RobotAsleepError("the motors are off; call wake_up() before moving the robot")

    def busy(self):
        return self.watchdog.busy() if self.watchdog is not None else contextlib.nullcontext()

    @contextlib.contextmanager
    def moving(self):
        """A blocking motion of the body: the cameras' frames count again only from its end."""
        try:
            with self.busy():
                yield
        finally:
            self.still_since = self._now()

    def _on_watchdog(self) -> None:
        self._link.send("ALMotion", "stopMove")
        self._link.send("ALMotion", "killAll")
        self.fault = self.watchdog.last_expiry if self.watchdog else "watchdog stopped motion"

    def arm(self) -> None:
        self.fault = None
        if self.watchdog is not None:
            self.watchdog.arm()
