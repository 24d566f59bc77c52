"""Viewing rays meeting planes, lines and each other (numpy, no I/O).

A ray is (origin, unit direction) in one frame. Every function refuses the
degenerate cases (a ray parallel to the plane, rays with no baseline) with a
GeometryError rather than return a NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.errors import GeometryError

PARALLEL_COS = 1e-6  # |cos| below this between a ray and a plane normal: parallel
MIN_TRIANGULATION_ANGLE_RAD = 1e-4  # rays closer than this in direction have no usable baseline


@dataclass(frozen=True)
class Ray:
    origin: NDArray[np.float64]
    direction: NDArray[np.float64]  # unit length

    @classmethod
    def make(cls, origin: ArrayLike, direction: ArrayLike) -> Ray:
        o = np.asarray(origin, dtype=float)
        d = np.asarray(direction, dtype=float)
        norm = np.linalg.norm(d)
        if o.shape != (3,) or d.shape != (3,) or not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))) or norm == 0:
            raise GeometryError("a ray needs a finite 3D origin and a finite, non-zero 3D direction")
        return cls(o, d / norm)

    def at(self, distance_m: float) -> NDArray[np.float64]:
        return self.origin + distance_m * self.direction


@dataclass(frozen=True)
class Triangulation:
    point: NDArray[np.float64]
    ray_distances_m: tuple[float, float]  # along each ray to its closest point
    gap_m: float  # distance between the two rays where they pass closest
    angle_rad: float  # between the two rays: the wider, the better conditioned


def intersect_plane(ray: Ray, plane_point: ArrayLike, plane_normal: ArrayLike) -> tuple[NDArray[np.float64], float]:
    """Where the ray meets the plane, and how far along the ray; only in front of the ray's origin."""
    n = np.asarray(plane_normal, dtype=float)
    p = np.asarray(plane_point, dtype=float)
    cos = float(ray.direction @ n)
    if abs(cos) < PARALLEL_COS:
        raise GeometryError("the viewing ray runs parallel to the support plane: no depth from it")
    t = float((p - ray.origin) @ n) / cos
    if t <= 0:
        raise GeometryError("the support plane is behind the camera along this ray")
    return ray.at(t), t


def height_on_vertical(ray: Ray, foot_m: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> float:
    """Height above `foot_m` of the vertical line's point closest to the ray (e.g. the top of an object)."""
    u = np.asarray(up, dtype=float)
    u = u / np.linalg.norm(u)
    foot = np.asarray(foot_m, dtype=float)
    # Closest points of two lines: foot + s*u and origin + t*d.
    w = foot - ray.origin
    b = float(u @ ray.direction)
    denominator = 1.0 - b * b
    if denominator < PARALLEL_COS:
        raise GeometryError("the viewing ray is vertical: it cannot measure a height")
    s = (b * float(ray.direction @ w) - float(u @ w)) / denominator
    return float(s)


def triangulate(ray_a: Ray, ray_b: Ray) -> Triangulation:
    """Midpoint of the shortest segment between two rays (two views of the same point)."""
    d1, d2 = ray_a.direction, ray_b.direction
    angle = float(np.arccos(np.clip(d1 @ d2, -1.0, 1.0)))
    if angle < MIN_TRIANGULATION_ANGLE_RAD:
        raise GeometryError("the two views see the point along the same direction: no baseline to triangulate")
    w = ray_a.origin - ray_b.origin
    b = float(d1 @ d2)
    d, e = float(d1 @ w), float(d2 @ w)
    denominator = 1.0 - b * b
    t1 = (b * e - d) / denominator
    t2 = (e - b * d) / denominator
    if t1 <= 0 or t2 <= 0:
        raise GeometryError("the two rays meet behind a camera: the observations do not agree")
    p1, p2 = ray_a.at(t1), ray_b.at(t2)
    return Triangulation((p1 + p2) / 2, (t1, t2), float(np.linalg.norm(p1 - p2)), angle)
