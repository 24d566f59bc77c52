"""Pure geometry of the grasp phases: where the target should sit relative to the base, and how to get it there.

All points are in the robot's base frame (base_footprint: x forward, y left, z up, metres). A base
move (dx, dy, dtheta) is NAOqi's moveTo: a translation in the frame the robot has when the move
starts, then the heading change; it ends with the robot at that pose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.config import GraspSettings
from backend.geometry.transforms import apply, invert, wrap_angle
from backend.kinematics.cameras import T_base_camera
from backend.kinematics.urdf_model import RobotModel
from backend.pepper import HEAD_PITCH_LIMITS_RAD, HEAD_YAW_LIMITS_RAD


@dataclass(frozen=True)
class BaseMove:
    x_m: float
    y_m: float
    theta_rad: float

    @property
    def distance_m(self) -> float:
        return math.hypot(self.x_m, self.y_m)


def ideal_grasp_point(hand: str, x_m: float, lateral_m: float) -> NDArray[np.float64]:
    """Where the target's (x, y) should be for `hand`: ahead of the base and to that hand's side."""
    return np.array([x_m, -lateral_m if hand == "right" else lateral_m])


def move_placing_target(target_base: ArrayLike, wanted_xy: ArrayLike, theta_rad: float | None = None) -> BaseMove:
    """The base move after which the target, now at `target_base`, sits at `wanted_xy` in the new base frame.

    `theta_rad` is the heading change wanted (e.g. to square up to a table); by default the heading
    turns so that the target's bearing becomes the wanted point's bearing.
    """
    t = np.asarray(target_base, dtype=float)[:2]
    w = np.asarray(wanted_xy, dtype=float)[:2]
    if theta_rad is None:
        theta = wrap_angle(math.atan2(t[1], t[0]) - math.atan2(w[1], w[0]))
    else:
        theta = wrap_angle(theta_rad)
    c, s = math.cos(theta), math.sin(theta)
    origin = t - np.array([[c, -s], [s, c]]) @ w
    return BaseMove(float(origin[0]), float(origin[1]), theta)


def move_towards(target_base: ArrayLike, standoff_m: float, max_step_m: float) -> BaseMove:
    """Face the target and drive towards it, stopping `standoff_m` short, at most `max_step_m` this move."""
    t = np.asarray(target_base, dtype=float)[:2]
    distance = float(np.linalg.norm(t))
    theta = math.atan2(t[1], t[0])
    travel = min(max(distance - standoff_m, 0.0), max_step_m)
    return BaseMove(travel * math.cos(theta), travel * math.sin(theta), theta)


def stance_for(
    hand: str,
    grasp: GraspSettings,
    edge_normal_odom: ArrayLike | None,
    edge_inside_m: float = 0.0,
    base_heading_rad: float = 0.0,
    closer_m: float = 0.0,
) -> tuple[NDArray[np.float64], float | None, NDArray[np.float64] | None]:
    """Where the target should sit in the base frame for the grasp, the heading change to square up, and
    the edge's outward normal (x, y) in the base frame.

    With a measured edge (its outward normal in the odometry frame, the base heading `base_heading_rad`
    there, the target `edge_inside_m` beyond the edge) the base faces square across it, standing
    `edge_clearance_m` back from it; without one, it keeps facing the target. `closer_m` brings the stance
    that much nearer the target (a reach that needed more lean than the balance allows), down to
    `min_grasp_x_m` ahead.
    """
    if edge_normal_odom is None:
        x = max(grasp.ideal_grasp_x_m - closer_m, grasp.min_grasp_x_m)
        return ideal_grasp_point(hand, x, grasp.ideal_grasp_lateral_m), None, None
    n = np.asarray(edge_normal_odom, dtype=float)
    c, s = math.cos(base_heading_rad), math.sin(base_heading_rad)
    normal = np.array([c * n[0] + s * n[1], -s * n[0] + c * n[1]])  # rotated into the base frame
    x = min(max(edge_inside_m + grasp.edge_clearance_m, grasp.ideal_grasp_x_m), grasp.max_grasp_x_m)
    x = max(x - closer_m, grasp.min_grasp_x_m)
    facing = math.atan2(-normal[1], -normal[0])
    return ideal_grasp_point(hand, x, grasp.ideal_grasp_lateral_m), facing, normal


def planned_base_path(
    target_base: ArrayLike,
    wanted_xy: ArrayLike,
    theta_rad: float | None,
    standoff_m: float | None,
    reached_m: float,
) -> list[tuple[float, float]]:
    """The base's planned way in, as (x, y) waypoints in the base frame: here, the approach's stand-off
    (`standoff_m` short of the target, when it is farther than that by more than `reached_m`; None once
    the approach is over), and the grasp stance that puts the target at `wanted_xy` (heading change `theta_rad`)."""
    t = np.asarray(target_base, dtype=float)[:2]
    points = [(0.0, 0.0)]
    distance = float(np.linalg.norm(t))
    if standoff_m is not None and distance > standoff_m + reached_m:
        points.append(tuple(float(v) for v in t * (1.0 - standoff_m / distance)))
    stance = move_placing_target(target_base, wanted_xy, theta_rad)
    points.append((stance.x_m, stance.y_m))
    return points


def target_after_move(target_base: ArrayLike, move: BaseMove) -> NDArray[np.float64]:
    """Where a static point in the old base frame is in the base frame after `move`."""
    c, s = math.cos(move.theta_rad), math.sin(move.theta_rad)
    T = np.array([[c, -s, 0.0, move.x_m], [s, c, 0.0, move.y_m], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    return apply(invert(T), np.asarray(target_base, dtype=float))


def choose_hand(target_base: ArrayLike, preferred: str) -> str:
    """`preferred` when it is "right" or "left"; for "auto", the hand on the target's side."""
    if preferred in ("right", "left"):
        return preferred
    return "left" if float(np.asarray(target_base, dtype=float)[1]) > 0.0 else "right"


def aim_head(
    model: RobotModel,
    joints: Mapping[str, float],
    camera: str,
    point_base: ArrayLike,
    iterations: int = 6,
) -> tuple[float, float]:
    """HeadYaw and HeadPitch that put `point_base` on `camera`'s optical axis (within the joint limits)."""
    target = np.asarray(point_base, dtype=float)
    current = dict(joints)
    yaw, pitch = float(current.get("HeadYaw", 0.0)), float(current.get("HeadPitch", 0.0))
    for _ in range(iterations):
        current["HeadYaw"], current["HeadPitch"] = yaw, pitch
        p = apply(invert(T_base_camera(model, camera, current)), target)  # optical frame: x right, y down, z ahead
        if p[2] <= 1e-6:  # behind the camera: turn the head halfway towards it first
            yaw = float(np.clip(math.atan2(target[1], target[0]), *HEAD_YAW_LIMITS_RAD))
            continue
        yaw = float(np.clip(yaw - math.atan2(p[0], p[2]), *HEAD_YAW_LIMITS_RAD))
        pitch = float(np.clip(pitch + math.atan2(p[1], p[2]), *HEAD_PITCH_LIMITS_RAD))
    return yaw, pitch
