"""Fusing looks at a static target: better with each look, robust to an outlier, restarts when wrong."""

from __future__ import annotations

import numpy as np
import pytest

from backend.perception.depth import DepthEstimate
from backend.perception.tracking import TargetTrack
from robot_adapters.interface import BasePose

TARGET_ODOM = np.array([2.0, 0.5, 0.8])


def _look(pose: BasePose, error=(0.0, 0.0, 0.0), sigma=0.05) -> DepthEstimate:
    c, s = np.cos(pose.theta_rad), np.sin(pose.theta_rad)
    d = TARGET_ODOM[:2] - (pose.x_m, pose.y_m)
    in_base = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], TARGET_ODOM[2]]) + error
    return DepthEstimate(in_base, float(np.linalg.norm(in_base)), sigma, "test")


def test_looks_from_different_poses_land_on_the_same_point_in_odometry():
    track = TargetTrack()
    for pose in (BasePose(0, 0, 0), BasePose(0.5, -0.2, 0.4), BasePose(1.0, 0.3, -0.3)):
        assert track.update(_look(pose), pose)
    assert track.point_odom_m == pytest.approx(TARGET_ODOM)
    assert track.in_base(BasePose(1.0, 0.5, 0.0)) == pytest.approx((1.0, 0.0, 0.8))


def test_noisy_looks_average_out_and_the_uncertainty_shrinks():
    rng = np.random.default_rng(0)
    track = TargetTrack()
    pose = BasePose(0.2, 0.1, 0.1)
    uncertainties = []
    for _ in range(30):
        track.update(_look(pose, rng.normal(0, 0.05, 3)), pose)
        uncertainties.append(track.uncertainty_m)
    assert np.linalg.norm(track.point_odom_m - TARGET_ODOM) < 0.03
    assert uncertainties[-1] < uncertainties[0] / 4


def test_an_outlier_is_refused_and_changes_nothing():
    track = TargetTrack()
    pose = BasePose()
    for _ in range(5):
        track.update(_look(pose, sigma=0.02), pose)
    before = track.point_odom_m.copy()
    assert not track.update(_look(pose, error=(0.6, 0.0, 0.0), sigma=0.02), pose)
    assert track.point_odom_m == pytest.approx(before)


def test_a_run_of_refusals_restarts_the_track_on_the_new_evidence():
    track = TargetTrack()
    pose = BasePose()
    for _ in range(5):
        track.update(_look(pose, sigma=0.02), pose)
    moved = (0.6, 0.0, 0.0)
    results = [track.update(_look(pose, error=moved, sigma=0.02), pose) for _ in range(3)]
    assert results == [False, False, True]
    assert track.point_odom_m == pytest.approx(TARGET_ODOM + moved)


def test_driving_makes_the_track_less_certain():
    track = TargetTrack()
    track.update(_look(BasePose(), sigma=0.01), BasePose())
    far = BasePose(3.0, 0.0, 0.0)
    track.update(_look(far, sigma=1.0), far)  # a poor look after driving 3 m
    assert track.uncertainty_m > 0.01


def test_a_restart_from_a_better_look_drops_the_biased_earlier_looks():
    track = TargetTrack()
    far = BasePose(0.0, 0.5, 0.0)
    for _ in range(5):  # from afar, each look 6 cm short along its ray and sure of itself
        track.update(_look(far, error=(-0.06, 0.0, 0.0), sigma=0.01), far)
    assert track.point_odom_m[0] == pytest.approx(TARGET_ODOM[0] - 0.06, abs=1e-6)
    near = BasePose(1.5, 0.6, -0.2)
    track.restart(_look(near, sigma=0.02), near)
    assert track.point_odom_m == pytest.approx(TARGET_ODOM)
    assert track.looks == 1 and track.uncertainty_m == pytest.approx(0.02)


def test_a_track_agrees_with_a_look_within_its_gate_or_a_wider_floor():
    pose = BasePose()
    track = TargetTrack()
    assert track.agrees(_look(pose, error=(5.0, 0, 0)), pose)  # an empty track takes anything
    track.update(_look(pose, sigma=0.02), pose)
    near, far = _look(pose, error=(0.05, 0, 0), sigma=0.02), _look(pose, error=(0.2, 0, 0), sigma=0.02)
    assert track.agrees(near, pose)
    assert not track.agrees(far, pose)
    assert track.agrees(far, pose, floor_m=0.25)
    assert track.gap_m(far, pose) == pytest.approx(0.2, abs=1e-9)
