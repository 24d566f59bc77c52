"""Does the refine still converge? A pure tracker of the errors each refine look measures.

The refine moves the base until the target sits at the grasp stance. It goes on while its looks bring the
target closer, in position or in heading, and stops after a few looks in a row that bring neither. The
goal itself can change under it: the table's edge is first measured (the stance then squares up to it, and
a heading error appears that no move made), the edge's direction is measured again differently, or the
other hand is chosen. Errors against different goals cannot be compared, so such a change starts afresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RefineGoal:
    """What the stance is defined by: the hand and the edge's outward normal in the odometry frame, if known."""

    hand: str
    edge_heading_rad: float | None = None

    def differs_from(self, other: RefineGoal | None, new_goal_turn_rad: float) -> bool:
        """Whether `other` is another goal: another hand, an edge measured or lost, or the edge turned by more
        than `new_goal_turn_rad`."""
        if other is None or self.hand != other.hand:
            return True
        if (self.edge_heading_rad is None) != (other.edge_heading_rad is None):
            return True
        if self.edge_heading_rad is None or other.edge_heading_rad is None:
            return False
        turn = math.remainder(self.edge_heading_rad - other.edge_heading_rad, math.tau)
        return abs(turn) > new_goal_turn_rad


@dataclass
class ConvergenceWatch:
    """Counts the looks in a row that bring the target no closer to the stance; `stalled` once that is
    `stall_looks`. A look that improves the best position error by `min_progress_m`, or the best heading
    error by `min_progress_rad`, is progress; an edge turned by more than `new_goal_turn_rad` is a new goal."""

    min_progress_m: float
    min_progress_rad: float
    stall_looks: int
    new_goal_turn_rad: float
    goal: RefineGoal | None = None
    best_position_m: float = math.inf
    best_heading_rad: float = math.inf
    looks_without_progress: int = 0

    def update(self, goal: RefineGoal, position_error_m: float, heading_error_rad: float) -> bool:
        """Record one look; True when the refine has stopped converging."""
        if not (math.isfinite(position_error_m) and math.isfinite(heading_error_rad)):
            raise ValueError("refine errors must be finite")
        if goal.differs_from(self.goal, self.new_goal_turn_rad):
            self.goal = goal
            self.best_position_m = self.best_heading_rad = math.inf
            self.looks_without_progress = 0
        progressed = (
            position_error_m < self.best_position_m - self.min_progress_m
            or heading_error_rad < self.best_heading_rad - self.min_progress_rad
        )
        self.best_position_m = min(self.best_position_m, position_error_m)
        self.best_heading_rad = min(self.best_heading_rad, heading_error_rad)
        self.looks_without_progress = 0 if progressed else self.looks_without_progress + 1
        return self.looks_without_progress >= self.stall_looks
