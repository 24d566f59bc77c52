"""The refine's convergence rule: it goes on while its looks bring the target closer to the stance, in
position or in heading, and a change of what the stance is (an edge measured, the other hand) starts afresh."""

import math

import pytest

from backend.config import GraspSettings
from backend.planner.convergence import ConvergenceWatch, RefineGoal

RIGHT = RefineGoal("right")
NEW_GOAL_TURN_RAD = GraspSettings().edge_turn_new_goal_rad


def watch(stall_looks: int = 2) -> ConvergenceWatch:
    return ConvergenceWatch(
        min_progress_m=0.01, min_progress_rad=0.03, stall_looks=stall_looks, new_goal_turn_rad=NEW_GOAL_TURN_RAD
    )


def test_looks_that_bring_the_target_closer_never_stall():
    w = watch()
    assert not any(w.update(RIGHT, e, 0.0) for e in (0.30, 0.20, 0.12, 0.08, 0.05))


def test_two_looks_in_a_row_without_a_centimetre_of_progress_stall():
    w = watch()
    assert not w.update(RIGHT, 0.20, 0.0)
    assert not w.update(RIGHT, 0.195, 0.0)  # 5 mm: not progress
    assert w.update(RIGHT, 0.21, 0.0)


def test_a_look_with_progress_resets_the_count():
    w = watch()
    w.update(RIGHT, 0.20, 0.0)
    w.update(RIGHT, 0.20, 0.0)
    assert not w.update(RIGHT, 0.15, 0.0)
    assert not w.update(RIGHT, 0.15, 0.0)
    assert w.update(RIGHT, 0.15, 0.0)


def test_squaring_up_to_the_edge_counts_as_progress_even_when_the_position_does_not_improve():
    edge = RefineGoal("right", 1.0)
    w = watch()
    w.update(edge, 0.10, 0.9)
    assert not w.update(edge, 0.12, 0.5)
    assert not w.update(edge, 0.12, 0.2)


def test_the_edge_measured_for_the_first_time_starts_afresh():
    # Two looks with no edge found and no progress, then the edge appears: the stance now squares up to it,
    # and the large heading error it brings is not a look that went backwards.
    w = watch()
    w.update(RIGHT, 0.33, 0.0)
    w.update(RIGHT, 0.33, 0.0)
    assert not w.update(RefineGoal("right", 0.9), 0.23, 0.95)
    assert w.looks_without_progress == 0


def test_an_edge_measured_again_in_about_the_same_direction_is_the_same_goal():
    w = watch()
    w.update(RefineGoal("right", 1.00), 0.10, 0.1)
    assert not w.update(RefineGoal("right", 1.05), 0.10, 0.1)
    assert w.update(RefineGoal("right", 0.98), 0.10, 0.1)


def test_a_differently_measured_edge_or_the_other_hand_is_a_new_goal():
    w = watch()
    w.update(RefineGoal("right", 1.0), 0.10, 0.1)
    w.update(RefineGoal("right", 1.0), 0.10, 0.1)
    assert not w.update(RefineGoal("right", 1.0 + 0.5), 0.10, 0.1)
    assert not w.update(RefineGoal("left", 1.5), 0.10, 0.1)
    assert w.looks_without_progress == 0


def test_edge_directions_compare_across_the_wrap_at_pi():
    assert not RefineGoal("right", math.pi - 0.02).differs_from(RefineGoal("right", -math.pi + 0.02), NEW_GOAL_TURN_RAD)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_error_is_refused(bad):
    with pytest.raises(ValueError, match="finite"):
        watch().update(RIGHT, bad, 0.0)


def test_how_far_an_edge_may_turn_and_stay_the_same_goal_is_the_watch_s_setting():
    assert RefineGoal("right", 1.0).differs_from(RefineGoal("right", 1.1), new_goal_turn_rad=0.05)
    assert not RefineGoal("right", 1.0).differs_from(RefineGoal("right", 1.1), new_goal_turn_rad=0.15)
