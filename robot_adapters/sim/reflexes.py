"""NAOqi's external-collision reflexes as pure functions: the base's security distance and arm speed clipping.

What NAOqi documents (ALMotion, "External-collision avoidance", NAOqi 2.5-2.8 docs):
- The base keeps a *tangential* security distance (default 0.10 m on Pepper) from every obstacle during a
  move, and stops at the *orthogonal* one (default 0.40 m) when driving straight at an obstacle at full
  speed. In between, the frontal stop distance "is proportional to the robot stopping distance": we take
  the stopping distance as v^2 / 2a (constant braking), so the distance grows with the square of the speed
  towards the obstacle. A move that would enter the zone is not started, or is stopped, and
  `ALMotion/MoveFailed` is raised with [cause "Safety", status (0 not started, 1 stopped), obstacle xyz].
- An arm's top speed "may be clipped if something is too close to this arm ... really too close, the
  authorized velocity is nearly zero", raising `ALMotion/Safety/ChainVelocityClipped`. The documentation
  gives no distances: we ramp linearly from a floor fraction at contact to full speed at a set distance
  (`SimSettings.arm_clip_*`), and field reports (a Pepper arm hardly moves over a desk unless protection is
  off) set the scale.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class ObstaclePoint:
    """The nearest point of one obstacle to the robot, as the reflex sees it (world frame, metres)."""

    distance_m: float
    direction_xy: tuple[float, float]  # unit vector, robot point -> obstacle point, horizontal
    point_xyz: tuple[float, float, float]


def frontal_security_distance_m(
    speed_towards_mps: float, tangential_m: float, orthogonal_m: float, full_speed_mps: float
) -> float:
    """The distance at which the base stops when driving at an obstacle this fast."""
    share = min(max(speed_towards_mps / full_speed_mps, 0.0), 1.0)
    return tangential_m + (orthogonal_m - tangential_m) * share * share


def security_breach(
    points: Iterable[ObstaclePoint],
    velocity_xy: Sequence[float],
    tangential_m: float,
    orthogonal_m: float,
    full_speed_mps: float,
) -> ObstaclePoint | None:
    """The obstacle point inside the security zone that the base is moving towards, or None.

    Moving away from (or along) an obstacle already too close stays allowed, as on Pepper: otherwise a
    robot that was pushed close could never leave.
    """
    vx, vy = velocity_xy
    for point in points:
        towards = vx * point.direction_xy[0] + vy * point.direction_xy[1]
        if towards <= 1e-6:
            continue
        if point.distance_m < frontal_security_distance_m(towards, tangential_m, orthogonal_m, full_speed_mps):
            return point
    return None


def arm_speed_fraction(distance_m: float, full_speed_distance_m: float, floor_fraction: float) -> float:
    """The share of its top speed an arm may use this close to an obstacle (1.0: not clipped)."""
    if not math.isfinite(distance_m) or distance_m >= full_speed_distance_m:
        return 1.0
    ramp = max(distance_m, 0.0) / full_speed_distance_m
    return floor_fraction + (1.0 - floor_fraction) * ramp
