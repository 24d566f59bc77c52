"""The grasp phases' pure geometry: where the base must stand, and the way it plans to get there."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.config import GraspSettings
from backend.planner.grasp_geometry import (
    move_placing_target,
    planned_base_path,
    stance_for,
    target_after_move,
)


def test_a_base_move_placing_the_target_puts_it_exactly_at_the_wanted_point():
    target = np.array([1.4, 0.6, 0.8])
    for theta in (None, 0.0, 0.7, -2.5):
        move = move_placing_target(target, (0.33, -0.14), theta)
        after = target_after_move(target, move)
        assert after[:2] == pytest.approx((0.33, -0.14), abs=1e-9)
        assert after[2] == pytest.approx(0.8)


def test_without_an_edge_the_stance_faces_the_target_at_the_ideal_point_on_the_hands_side():
    g = GraspSettings()
    right, facing, normal = stance_for("right", g, None)
    left, _, _ = stance_for("left", g, None)
    assert right.tolist() == pytest.approx([g.ideal_grasp_x_m, -g.ideal_grasp_lateral_m])
    assert left.tolist() == pytest.approx([g.ideal_grasp_x_m, g.ideal_grasp_lateral_m])
    assert facing is None and normal is None


def test_with_an_edge_the_stance_squares_up_to_it_and_stands_back_by_the_clearance():
    g = GraspSettings()
    outward = np.array([-math.cos(0.3), -math.sin(0.3), 0.0])  # the table's edge faces the robot, turned 0.3 rad
    wanted, facing, normal = stance_for("right", g, outward, edge_inside_m=0.05)
    assert facing == pytest.approx(0.3)
    assert normal.tolist() == pytest.approx(outward[:2].tolist())
    # The normal is kept in odometry: a base already turned 0.2 rad there has 0.1 rad left to turn.
    _, facing, normal = stance_for("right", g, outward, edge_inside_m=0.05, base_heading_rad=0.2)
    assert facing == pytest.approx(0.1)
    assert normal.tolist() == pytest.approx([-math.cos(0.1), -math.sin(0.1)])
    assert wanted[0] == pytest.approx(min(max(0.05 + g.edge_clearance_m, g.ideal_grasp_x_m), g.max_grasp_x_m))
    deep, _, _ = stance_for("right", g, outward, edge_inside_m=0.5)  # far in: no nearer than the arm allows
    assert deep[0] == pytest.approx(g.max_grasp_x_m)


def test_after_a_reach_the_balance_refused_the_stance_comes_closer_but_not_into_the_body():
    g = GraspSettings()
    outward = np.array([-1.0, 0.0, 0.0])
    usual, _, _ = stance_for("right", g, outward, edge_inside_m=0.1)
    closer, _, _ = stance_for("right", g, outward, edge_inside_m=0.1, closer_m=0.05)
    assert closer[0] == pytest.approx(usual[0] - 0.05)
    assert stance_for("right", g, None, closer_m=0.04)[0][0] == pytest.approx(g.ideal_grasp_x_m - 0.04)
    assert stance_for("right", g, None, closer_m=1.0)[0][0] == pytest.approx(g.min_grasp_x_m)
    tuned = GraspSettings(min_grasp_x_m=0.3)  # the body's room is a setting, read from the one passed in
    assert stance_for("right", tuned, outward, edge_inside_m=0.1, closer_m=1.0)[0][0] == pytest.approx(0.3)


def test_the_planned_path_runs_through_the_stand_off_to_the_stance():
    target = np.array([2.0, 0.0, 0.8])
    path = planned_base_path(target, (0.33, -0.14), None, standoff_m=0.6, reached_m=0.05)
    assert path[0] == (0.0, 0.0)
    assert path[1] == pytest.approx((1.4, 0.0))  # 0.6 m short of the target, on the way to it
    move = move_placing_target(target, (0.33, -0.14), None)
    assert path[2] == pytest.approx((move.x_m, move.y_m))
    assert len(path) == 3


def test_a_target_already_within_the_stand_off_or_a_finished_approach_plans_the_stance_only():
    target = np.array([0.62, 0.1, 0.8])
    assert len(planned_base_path(target, (0.33, -0.14), None, standoff_m=0.6, reached_m=0.05)) == 2
    assert len(planned_base_path(np.array([2.0, 0.0, 0.8]), (0.33, -0.14), 0.2, standoff_m=None, reached_m=0.05)) == 2


def _furthest_reach_m(posture: dict[str, float], side: str) -> float:
    """How far ahead of the base any hand frame gets on the joint-space way from Stand to `posture`."""
    from backend.kinematics.urdf_model import load_urdf
    from backend.pepper import URDF_PATH
    from robot_adapters.postures import POSTURES

    model = load_urdf(URDF_PATH)
    stand = dict(POSTURES["Stand"])
    furthest = -math.inf
    for fraction in np.linspace(0.0, 1.0, 21):
        q = dict(stand)
        q.update({name: stand[name] + fraction * (angle - stand[name]) for name, angle in posture.items()})
        furthest = max(furthest, *(model.fk(f"{side}_{frame}", q)[0, 3] for frame in ("grasp", "finger", "thumb")))
    return furthest


@pytest.mark.parametrize("hand", ["right", "left"])
def test_the_arm_on_its_way_to_the_pre_grasp_stays_clear_of_a_bottle_at_the_grasp_stance(hand):
    from backend.kinematics.ik_problem import preliminary_posture
    from backend.planner.phases import tucked_posture

    g = GraspSettings()
    bottle_front_m = g.ideal_grasp_x_m - 0.04  # a bottle of up to 8 cm across, at the ideal grasp point
    side = hand[0]
    assert _furthest_reach_m(tucked_posture(hand, g.tuck_elbow_roll_rad), side) < bottle_front_m - 0.03
    # The reference's preliminary posture, unbent, reaches into it: why the arm tucks.
    assert _furthest_reach_m(preliminary_posture(hand), side) > bottle_front_m - 0.01
