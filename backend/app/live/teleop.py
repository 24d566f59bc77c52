"""Teleop: the operator driving the robot by hand, between grasp phases.

A jog is a base velocity that lapses unless renewed within `jog_deadman_s`: the deadman, on a thread of its
own, stops the base at the deadline, so nothing else (a slow state read, a robot that raises) can delay the
stop of a jog whose client went away. Head, arm and hand moves, and the camera choice, go to the robot as
they are (clamped by the adapter). Every one is refused while a grasp phase moves the robot, and a resting
robot's refusal is the operator's 409 with the way out (`RESTING`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from backend.app.live.robot_link import RobotLink, changes_the_robot, motion
from backend.app.live.session_control import SessionControl
from backend.config import Settings
from backend.errors import AppCommandError


class Teleop:
    def __init__(self, settings: Callable[[], Settings], link: RobotLink, sessions: SessionControl) -> None:
        self._settings = settings
        self.link = link
        self.sessions = sessions
        self._jog = threading.Condition()
        self._jog_until = 0.0
        self._jogging = False
        self._stopping = False
        self._deadman: threading.Thread | None = None

    # -- the jog deadman -----------------------------------------------------------------------

    def start(self) -> None:
        self._deadman = threading.Thread(target=self._jog_deadman, name="jog-deadman", daemon=True)
        self._deadman.start()

    def stop(self) -> None:
        """The deadman ends (`join` waits for it)."""
        with self._jog:
            self._stopping = True
            self._jog.notify_all()

    def join(self) -> None:
        if self._deadman is not None:
            self._deadman.join(timeout=2.0)

    def _jog_deadman(self) -> None:
        """Stop the base when a jog has not been renewed by its deadline."""
        while True:
            with self._jog:
                if self._stopping:
                    return
                if not self._jogging:
                    self._jog.wait()
                    continue
                remaining_s = self._jog_until - time.monotonic()
                if remaining_s > 0:
                    self._jog.wait(remaining_s)
                    continue
                self._jogging = False
            self.link.safe(lambda: self.link.adapter.move_toward(0.0, 0.0, 0.0))

    def end_jog(self) -> None:
        """The jog is over: the deadman has nothing to stop (the caller stops the base)."""
        with self._jog:
            self._jogging = False
            self._jog.notify_all()

    # -- the operator's moves ------------------------------------------------------------------

    @changes_the_robot
    def jog(self, vx: float, vy: float, wz: float) -> dict:
        self.sessions.require_idle("teleop")
        a = self._settings().app
        vx, vy = (max(-a.max_jog_speed_mps, min(a.max_jog_speed_mps, v)) for v in (vx, vy))
        wz = max(-a.max_jog_yaw_rate_rad_s, min(a.max_jog_yaw_rate_rad_s, wz))
        with motion():
            sent = self.link.adapter.move_toward(vx, vy, wz)
        with self._jog:
            self._jogging = bool(vx or vy or wz)
            self._jog_until = time.monotonic() + a.jog_deadman_s
            self._jog.notify_all()
        return {
            "vx_mps": sent.vx_mps,
            "vy_mps": sent.vy_mps,
            "wz_rad_s": sent.wz_rad_s,
            "expires_in_s": a.jog_deadman_s,
        }

    @changes_the_robot
    def head(self, yaw: float, pitch: float, duration_s: float) -> dict:
        self.sessions.require_idle("teleop")
        with motion():
            sent = self.link.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], duration_s)
        return {"names": list(sent.names), "angles_rad": list(sent.angles_rad), "clamped": list(sent.clamped)}

    @changes_the_robot
    def arm(self, names: list[str], angles: list[float], duration_s: float) -> dict:
        self.sessions.require_idle("teleop")
        limits = self.link.adapter.joint_limits()
        unknown = [n for n in names if n not in limits]
        if unknown:
            raise AppCommandError(f"unknown joints {unknown}")
        with motion():
            sent = self.link.adapter.interpolate_angles(names, angles, duration_s)
        return {"names": list(sent.names), "angles_rad": list(sent.angles_rad), "clamped": list(sent.clamped)}

    @changes_the_robot
    def hand(self, side: str, action: str) -> dict:
        self.sessions.require_idle("teleop")
        adapter = self.link.adapter
        with motion():
            sent = adapter.open_hand(side) if action == "open" else adapter.close_hand(side)
        return {"side": sent.side, "opening": sent.achieved_opening}

    @changes_the_robot
    def select_camera(self, camera: str) -> None:
        self.sessions.require_idle("switching cameras")
        self.link.adapter.select_camera(camera)  # type: ignore[arg-type]
        self.link.camera = camera


__all__ = ["Teleop"]
