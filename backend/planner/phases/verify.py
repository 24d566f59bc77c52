"""verify: a hand that closed on nothing is nearly shut: the grasp missed."""

from __future__ import annotations

from backend.errors import PhaseFailure
from backend.planner.context import PhaseContext
from backend.planner.phases.common import _hand, hand_is_empty
from backend.planner.records import FailureCause


def run_verify(ctx: PhaseContext) -> None:
    hand = _hand(ctx.plan)
    empty, opening = hand_is_empty(ctx, hand)
    ctx.observe({"hand_opening": round(opening, 3), "empty": empty})
    if empty:
        raise PhaseFailure(FailureCause.GRASP_MISSED, f"the {hand} hand closed to {opening:.2f}: it holds nothing")
