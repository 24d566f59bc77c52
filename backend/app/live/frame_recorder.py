"""Live camera frames kept with the running session, in the session store: at `record_frames_hz`, within
`record_budget_mb` per session, each with its calibration, its pose and the robot's state beside it (what a
replay needs for its camera and transforms)."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from backend.app.live.feed import FramePacket
from backend.app.schemas import RobotStateMessage
from backend.config import Settings
from backend.errors import PepperGraspError
from backend.planner.machine import GraspMachine

log = logging.getLogger(__name__)


class FrameRecorder:
    def __init__(
        self,
        settings: Callable[[], Settings],
        store: Any | None,
        machine: Callable[[], GraspMachine | None],
        state: Callable[[], RobotStateMessage | None],
    ) -> None:
        self._settings = settings
        self.store = store
        self._machine = machine  # the session's machine, if any
        self._state = state  # the robot's newest state known, if any
        self._recorded: tuple[str | None, float, int] = (None, -math.inf, 0)  # session, last frame's time, bytes

    def record(self, packet: FramePacket) -> None:
        """Keep the live frame with the running session, at `record_frames_hz`, within `record_budget_mb`."""
        app, machine = self._settings().app, self._machine()
        if app.record_frames_hz <= 0 or self.store is None or machine is None or machine.finished:
            return
        session_id = machine.session.id
        if self._recorded[0] != session_id:
            self._recorded = (session_id, -math.inf, 0)
        _, last_s, spent = self._recorded
        now = packet.info.capture_time_s
        if now - last_s < 1.0 / app.record_frames_hz or spent + len(packet.jpeg) > app.record_budget_mb * 1e6:
            return
        try:
            self.store.save_jpeg(
                session_id,
                f"live-{packet.info.camera}",
                packet.jpeg,
                (packet.info.width_px, packet.info.height_px),
                now,
                self._live_frame_data(packet),
                phase=machine.running_phase,
            )
        except PepperGraspError:
            log.exception("a live frame could not be kept")
            return
        self._recorded = (session_id, now, spent + len(packet.jpeg))

    def _live_frame_data(self, packet: FramePacket) -> dict[str, Any]:
        """What a kept live frame records beside its JPEG: its calibration and pose (for a replay's camera
        and transforms), and the robot's state when it was taken."""
        info = packet.info
        state = self._state()
        return {
            "camera": info.camera,
            "live": True,
            "fx_px": info.fx_px,
            "fy_px": info.fy_px,
            "cx_px": info.cx_px,
            "cy_px": info.cy_px,
            "T_base_camera": info.T_base_camera,
            "state": None if state is None else state.model_dump(mode="json"),
        }


__all__ = ["FrameRecorder"]
