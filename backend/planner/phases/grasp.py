"""grasp: close the hand."""

from __future__ import annotations

from backend.planner.context import PhaseContext
from backend.planner.phases.common import _hand


def run_grasp(ctx: PhaseContext) -> None:
    hand = _hand(ctx.plan)
    sent = ctx.adapter.close_hand(hand)
    ctx.observe({"hand_opening": round(sent.achieved_opening, 3)})
