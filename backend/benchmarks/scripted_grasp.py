"""A reach-and-grasp episode scripted from ground truth: the simulator's own end-to-end check.

No perception and no planner: the bottle's true position drives a fixed
sequence (drive in front of the table, preliminary posture, pre-grasp, grasp,
close, lift) through the robot-adapter interface and the whole-body IK. It
measures how well the simulated robot, its hand and the IK work together, and
is the upper bound the perception-driven planner is compared with.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from backend.geometry.transforms import invert, planar_transform
from backend.kinematics.ik import Kinematics
from backend.kinematics.ik_problem import SIDE_GRASP, FullOrientation, IkRequest, preliminary_posture
from backend.pepper import ARMS, LEG_JOINTS
from robot_adapters.interface import RobotAdapter
from robot_adapters.sim.session import GroundTruth

STANDOFF_FROM_EDGE_M = 0.27  # base centre to the table edge: the skirt clears the legs, the torso the top
BOTTLE_LATERAL_M = 0.14  # bottle this far to the side of the grasping hand's shoulder line
APPROACH_WAYPOINT_M = 0.5  # come in straight over the last half metre
PREGRASP_BACKOFF_M = 0.10
LIFT_M = 0.10
LIFTED_SUCCESS_M = 0.05  # bottle this far above the table, held, counts as a grasp
ARM_SPEED_S = 1.2  # seconds per arm move


@dataclass(frozen=True)
class EpisodeResult:
    success: bool
    failure: str | None
    robot_time_s: float
    wall_time_s: float
    lifted_m: float


def _stand_off_pose(truth: GroundTruth, hand: str) -> tuple[float, float, float]:
    """World pose in front of the table edge with the bottle at the grasping hand's sweet spot."""
    spec = truth.world_spec
    facing = spec.table.yaw_rad + math.pi  # look across the edge, into the table
    bottle = truth.target_centre_world()
    edge_normal = np.array([math.cos(spec.table.yaw_rad), math.sin(spec.table.yaw_rad)])
    edge_point = np.array(spec.table.centre_m) + edge_normal * spec.table.depth_m / 2
    inside = float((edge_point - bottle[:2]) @ edge_normal)  # bottle's distance in from the edge
    lateral = -BOTTLE_LATERAL_M if hand == "right" else BOTTLE_LATERAL_M
    T = planar_transform(0.0, 0.0, facing)
    offset = T[:2, :2] @ np.array([STANDOFF_FROM_EDGE_M + inside, lateral])
    x, y = bottle[:2] - offset
    return float(x), float(y), facing


def _relative(truth: GroundTruth, goal: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, yaw = truth.robot_pose()
    T_robot_goal = invert(planar_transform(x, y, yaw)) @ planar_transform(*goal)
    return float(T_robot_goal[0, 3]), float(T_robot_goal[1, 3]), math.atan2(T_robot_goal[1, 0], T_robot_goal[0, 0])


def run_episode(adapter: RobotAdapter, truth: GroundTruth, kinematics: Kinematics) -> EpisodeResult:
    wall0 = time.perf_counter()
    t0 = adapter.state().time_s

    def end(failure: str | None) -> EpisodeResult:
        lifted = truth.target_height_above_table_m()
        ok = failure is None and truth.held_by() is not None and lifted >= LIFTED_SUCCESS_M
        return EpisodeResult(
            ok, failure if not ok else None, adapter.state().time_s - t0, time.perf_counter() - wall0, lifted
        )

    # Which hand: the bottle's side as seen from the stand-off, right by default.
    hand = "right"
    goal = _stand_off_pose(truth, hand)
    facing = goal[2]
    waypoint = (
        goal[0] - APPROACH_WAYPOINT_M * math.cos(facing),
        goal[1] - APPROACH_WAYPOINT_M * math.sin(facing),
        facing,
    )
    for target in (waypoint, goal):
        for _attempt in range(3):  # odometry drifts: correct from the true pose, like a localised robot would
            move = adapter.move_to(*_relative(truth, target), timeout_s=40.0)
            if move.blocked_by_obstacle:
                return end("collision_blocked")
            dx, dy, dyaw = _relative(truth, target)
            if math.hypot(dx, dy) < 0.01 and abs(dyaw) < 0.02:
                break

    arm = ARMS[hand]
    adapter.open_hand(hand)
    prelim = preliminary_posture(hand)
    adapter.interpolate_angles(list(prelim), list(prelim.values()), ARM_SPEED_S)

    target = truth.target_in_base()
    start = {n: v for n, v in adapter.state().joints_rad.items() if n in kinematics.limits}
    grasp = kinematics.solve(IkRequest(hand, tuple(target), SIDE_GRASP, start=start, use_preliminary_posture=False))
    if not grasp.reached:
        return end("ik_failed")
    T_grasp = kinematics.fk(arm.grasp_frame, grasp.joints)
    approach = T_grasp[:3, 0].copy()
    approach[2] = 0.0
    approach /= np.linalg.norm(approach)
    orientation = FullOrientation(tuple(map(tuple, T_grasp[:3, :3])))
    pre = kinematics.solve(
        IkRequest(
            hand,
            tuple(target - PREGRASP_BACKOFF_M * approach),
            orientation,
            start=grasp.joints,
            use_preliminary_posture=False,
        )
    )
    lift = kinematics.solve(
        IkRequest(hand, tuple(target + (0, 0, LIFT_M)), orientation, start=grasp.joints, use_preliminary_posture=False)
    )
    if not (pre.reached and lift.reached):
        return end("ik_failed")
    joints = [*arm.joints, *LEG_JOINTS]
    for solution in (pre, grasp):
        adapter.interpolate_angles(joints, [solution.joints[n] for n in joints], ARM_SPEED_S)
    adapter.close_hand(hand)
    adapter.interpolate_angles(joints, [lift.joints[n] for n in joints], ARM_SPEED_S)
    adapter.wait(0.5)  # a slipping bottle shows itself
    return end(None if truth.held_by() else "grasp_missed")
