"""Rigid transforms: composition, inversion and the rotation parametrisations agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.geometry import transforms as tf
from backend.geometry.transforms import planar_between, planar_compose, wrap_angle


def _random_rotation(rng):
    return tf.axis_angle_to_matrix(rng.normal(size=3), rng.uniform(-np.pi, np.pi))


def test_composition_is_thesis_equation_4_6():
    rng = np.random.default_rng(0)
    R1, R0 = _random_rotation(rng), _random_rotation(rng)
    t1, t0 = rng.normal(size=3), rng.normal(size=3)
    T_2_0 = tf.make_transform(R1, t1) @ tf.make_transform(R0, t0)
    assert T_2_0[:3, :3] == pytest.approx(R1 @ R0)  # eq. 4.7
    assert T_2_0[:3, 3] == pytest.approx(R1 @ t0 + t1)  # eq. 4.8


def test_inverse_undoes_a_transform():
    rng = np.random.default_rng(1)
    T = tf.make_transform(_random_rotation(rng), rng.normal(size=3))
    points = rng.normal(size=(10, 3))
    assert tf.apply(tf.invert(T), tf.apply(T, points)) == pytest.approx(points)
    assert tf.invert(T) @ T == pytest.approx(np.eye(4))


def test_rpy_and_quaternions_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(50):
        R = _random_rotation(rng)
        assert tf.rpy_to_matrix(*tf.matrix_to_rpy(R)) == pytest.approx(R, abs=1e-9)
        assert tf.quaternion_xyzw_to_matrix(tf.matrix_to_quaternion_xyzw(R)) == pytest.approx(R, abs=1e-9)


def test_rpy_is_the_urdf_fixed_axis_convention():
    assert tf.rpy_to_matrix(0.1, 0.2, 0.3) == pytest.approx(tf.rot_z(0.3) @ tf.rot_y(0.2) @ tf.rot_x(0.1))


def test_angles_between_rotations_and_vectors():
    assert tf.rotation_angle_between(np.eye(3), tf.rot_x(0.7)) == pytest.approx(0.7)
    assert tf.angle_between_vectors((1, 0, 0), (0, 2, 0)) == pytest.approx(np.pi / 2)


def test_zero_axis_is_refused():
    with pytest.raises(ValueError):
        tf.axis_angle_to_matrix((0, 0, 0), 1.0)


@pytest.mark.parametrize("delta", [(0.8, 0.3, 2.5), (-0.2, 0.5, -3.0), (0.0, 0.0, 0.7), (1.5, -0.4, 0.0)])
def test_a_planar_move_and_the_move_between_two_poses_undo_each_other(delta):
    start = (0.4, -1.2, 2.9)
    end = planar_compose(start, delta)
    assert planar_between(start, end) == pytest.approx((delta[0], delta[1], wrap_angle(delta[2])))


def test_moves_chained_from_where_each_ends_reach_the_goal_and_evenly_split_ones_do_not():
    goal = (0.8, 0.3, 2.5)
    pose = (0.0, 0.0, 0.0)
    for k in range(1, 5):  # each piece from the pose reached to the next waypoint on the straight way
        waypoint = (goal[0] * k / 4, goal[1] * k / 4, goal[2] * k / 4)
        pose = planar_compose(pose, planar_between(pose, waypoint))
    assert pose == pytest.approx(goal)
    arc = (0.0, 0.0, 0.0)
    for _ in range(4):
        arc = planar_compose(arc, (goal[0] / 4, goal[1] / 4, goal[2] / 4))
    assert math.hypot(arc[0] - goal[0], arc[1] - goal[1]) > 0.15  # the arc the evenly split moves drive
