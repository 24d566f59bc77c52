"""The grasp phases, each a function of the phase context: it returns when the phase succeeded, or raises
`PhaseFailure` with the cause. One module per phase; `common` holds what several share. Their tunables are
in `[grasp]` (`backend/config.py`).

search   turn in steps, scanning with the head; no bottle confirmed but a table or an unconfirmed bottle in
         sight: drive closer, look again; found: face it and triangulate it from two looks a sideways
         step apart.
approach the top camera steers the base to a stand-off in front of the target, a look after each leg.
refine   the bottom camera, two looks a sideways step apart (then back), measures the target (its looks
         replace the top camera's); small base moves until it sits within max_error of the ideal grasp
         point for the chosen hand.
reach    preliminary arm posture (tucked), whole-body IK (arm, hip, knee; the base stays still) to a
         pre-grasp point, the grasp point and a lift point: the preview; approved, the arm goes to the grasp.
grasp    close the hand.
verify   a hand that closed on nothing is nearly shut: the grasp missed.
lift     raise the object, wait, check the hand again: it dropped, or it is held.
"""

from __future__ import annotations

from backend.planner.phases.approach import run_approach
from backend.planner.phases.common import arm_protection_off, careful_move
from backend.planner.phases.grasp import run_grasp
from backend.planner.phases.lift import recover_arm, run_lift
from backend.planner.phases.reach import run_reach, tucked_posture
from backend.planner.phases.refine import run_refine
from backend.planner.phases.search import run_search
from backend.planner.phases.verify import run_verify
from backend.planner.records import Phase

__all__ = [
    "PHASE_BODIES",
    "arm_protection_off",
    "careful_move",
    "recover_arm",
    "run_approach",
    "run_grasp",
    "run_lift",
    "run_reach",
    "run_refine",
    "run_search",
    "run_verify",
    "tucked_posture",
]

PHASE_BODIES = {
    Phase.SEARCH: run_search,
    Phase.APPROACH: run_approach,
    Phase.REFINE: run_refine,
    Phase.REACH: run_reach,
    Phase.GRASP: run_grasp,
    Phase.VERIFY: run_verify,
    Phase.LIFT: run_lift,
}
