"""Where to stand to read an object on a table: in front of the side of the table's top nearest it, facing it.

Things kept on a table face out over its nearest edge (a carton's print is turned to the room), and that edge is
where a hand reaches them from. Pure geometry in one planar frame (metres).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

MIN_TOP_POINTS = 4  # fewer points of a table's top than this outline nothing


def table_footprint(top_points_xy: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The smallest rectangle holding the points seen of a table's top, as its 4 corners in order; None when
    too few points, or too few of them apart, outline anything."""
    import cv2

    points = np.asarray(top_points_xy, dtype=np.float64).reshape(-1, 2)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < MIN_TOP_POINTS:
        return None
    (cx, cy), (w, h), angle = cv2.minAreaRect((points * 1000.0).astype(np.float32))
    if min(w, h) < 50.0:  # under 5 cm across: a line, not a top
        return None
    return cv2.boxPoints(((cx, cy), (w, h), angle)).astype(np.float64) / 1000.0


def nearest_side(corners: NDArray[np.float64], point_xy: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    """How far `point_xy` lies from the footprint's nearest side, and that side's outward unit normal."""
    centre = corners.mean(axis=0)
    best: tuple[float, NDArray[np.float64]] | None = None
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        ab = b - a
        t = float(np.clip((point_xy - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
        distance = float(np.linalg.norm(point_xy - (a + t * ab)))
        normal = np.array([-ab[1], ab[0]]) / max(float(np.linalg.norm(ab)), 1e-12)
        if normal @ ((a + b) / 2 - centre) < 0:
            normal = -normal
        if best is None or distance < best[0]:
            best = (distance, normal)
    assert best is not None
    return best


def read_stance(
    corners: NDArray[np.float64], place_xy: NDArray[np.float64], distance_m: float
) -> tuple[NDArray[np.float64], float]:
    """The base position `distance_m` out from the place across the table's nearest side, and the heading that
    faces the place from there."""
    place = np.asarray(place_xy, dtype=np.float64)[:2]
    _, normal = nearest_side(corners, place)
    stance = place + distance_m * normal
    return stance, math.atan2(-normal[1], -normal[0])


def side_points(corners: NDArray[np.float64], step_m: float = 0.05) -> NDArray[np.float64]:
    """Points along the footprint's sides every `step_m`: the table as obstacles for a route."""
    points = []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        n = max(int(math.ceil(float(np.linalg.norm(b - a)) / step_m)), 1)
        points += [a + (b - a) * k / n for k in range(n)]
    return np.array(points)
