"""The simulated Pepper's hands: when each closing hand's paddles last moved (paddles that stopped on an
object end the hand's command once they have stalled a while), and what each hand holds (`grasp_mode`
"attach": an object between both paddles of a closing hand is held, unless it is too heavy, and let go
when the hand opens).

Owned by the adapter and called under its lock.
"""

from __future__ import annotations

from collections.abc import Mapping

from backend.config import SimSettings
from robot_adapters.sim.world import SimWorld

HAND_OPEN = 0.98
HAND_CLOSED = 0.02


class HandGrasps:
    def __init__(self, world: SimWorld, settings: SimSettings) -> None:
        self._world = world
        self._settings = settings
        self._moved_s: dict[str, float] = {}  # side -> robot time the paddles last moved

    def started(self, side: str, time_s: float) -> None:
        self._moved_s[side] = time_s

    def stalled(self, side: str, time_s: float) -> bool:
        return time_s - self._moved_s.get(side, time_s) >= self._settings.hand_stall_s

    def stop_tracking(self, side: str) -> None:
        self._moved_s.pop(side, None)

    def clear(self) -> None:
        self._moved_s.clear()

    def update(
        self, goal: Mapping[str, float], measured: Mapping[str, float], before: Mapping[str, float], time_s: float
    ) -> None:
        """After a control step: `goal` the joints' goals, `measured` where they are now, `before` a step ago."""
        w = self._world
        for side, joint in (("right", "RHand"), ("left", "LHand")):
            closing = goal[joint] < measured[joint] - 1e-4
            opening = goal[joint] > measured[joint] + 1e-3
            if side in self._moved_s and abs(measured[joint] - before[joint]) > 1e-4:
                self._moved_s[side] = time_s
            if opening and side in w.attachments:
                w.detach(side)
            if self._settings.grasp_mode == "attach" and closing and side not in w.attachments:
                for body in w.held_by_both_paddles(side):
                    # Heavier than the hand can lift: it slips out instead of being held.
                    if w.mass_of(body) <= self._settings.hand_payload_kg:
                        w.attach(side, body)
                        break
