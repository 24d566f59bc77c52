"""A base route around the obstacles on the map: straight when it can be, else through one waypoint.

Pure geometry in the base frame (x forward, y left, metres). The base is a disc that must pass every obstacle
point at least `clearance_m` from its centre. Two kinds of obstacle point are not the route's business: one
within the clearance of the start (the base is beside it already: its security distance governs the move
away), and one within the clearance of the goal (the goal stands by it on purpose, a table's legs at the
stand-off; the final approach deals with those).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

DETOUR_OFFSETS_M = (0.3, 0.45, 0.6, 0.8, 1.0, 1.3)  # sideways from the straight line, tried in turn


def segment_distances(a: NDArray[np.float64], b: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray:
    """Distance from each point to the segment a-b."""
    ab = b - a
    length2 = float(ab @ ab)
    if length2 < 1e-12:
        return np.linalg.norm(points - a, axis=1)
    t = np.clip((points - a) @ ab / length2, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def _in_the_way(points: NDArray[np.float64], start, goal, clearance_m: float) -> NDArray[np.float64]:
    far_from_ends = (np.linalg.norm(points - start, axis=1) >= clearance_m) & (
        np.linalg.norm(points - goal, axis=1) >= clearance_m
    )
    return points[far_from_ends]


def is_clear(start: ArrayLike, goal: ArrayLike, obstacles_xy: ArrayLike, clearance_m: float) -> bool:
    """Does the straight line from start to goal keep `clearance_m` from every obstacle that is in the way?"""
    a, b = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    relevant = _in_the_way(np.asarray(obstacles_xy, float).reshape(-1, 2), a, b, clearance_m)
    return _passes(a, b, relevant, clearance_m)


def _passes(a: NDArray[np.float64], b: NDArray[np.float64], points: NDArray[np.float64], clearance_m: float) -> bool:
    return not len(points) or bool(segment_distances(a, b, points).min() >= clearance_m)


def route_around(
    goal_xy: ArrayLike,
    obstacles_xy: ArrayLike,
    clearance_m: float,
    offsets_m: Sequence[float] = DETOUR_OFFSETS_M,
) -> list[tuple[float, float]]:
    """The points to drive through from the base's centre to the goal: [goal] when the straight line is clear
    (or no detour through one waypoint is: then the security distance decides on the way), else
    [waypoint, goal], the shortest such detour."""
    goal = np.asarray(goal_xy, float)[:2]
    points = np.asarray(obstacles_xy, float).reshape(-1, 2)
    if not (np.all(np.isfinite(goal)) and np.all(np.isfinite(points))):
        raise ValueError("a route's goal and obstacles must be finite")
    start = np.zeros(2)
    relevant = _in_the_way(points, start, goal, clearance_m)
    direct = [(float(goal[0]), float(goal[1]))]
    length = float(np.linalg.norm(goal))
    if _passes(start, goal, relevant, clearance_m) or length < 1e-6:
        return direct
    along, across = goal / length, np.array([-goal[1], goal[0]]) / length
    # Pass the nearest blocking obstacle on one side or the other, at its distance along the way.
    blocking = relevant[segment_distances(start, goal, relevant) < clearance_m]
    pivot = float(np.clip(min(blocking @ along), 0.0, length))
    best: tuple[float, NDArray[np.float64]] | None = None
    for offset in offsets_m:
        for side in (1.0, -1.0):
            waypoint = pivot * along + side * offset * across
            total = float(np.linalg.norm(waypoint) + np.linalg.norm(goal - waypoint))
            if best is not None and total >= best[0]:
                continue
            if _passes(start, waypoint, relevant, clearance_m) and _passes(waypoint, goal, relevant, clearance_m):
                best = (total, waypoint)
        if best is not None:
            break  # the smallest offset that works, on its shorter side
    if best is None:
        return direct
    w = best[1]
    return [(float(w[0]), float(w[1])), *direct]


def heading_to(point_xy: Sequence[float]) -> float:
    return math.atan2(point_xy[1], point_xy[0])
