"""Rays meeting planes, vertical lines and each other; degenerate cases refused."""

from __future__ import annotations

import numpy as np
import pytest

from backend.errors import GeometryError
from backend.geometry.rays import Ray, height_on_vertical, intersect_plane, triangulate


def test_a_ray_looking_down_meets_the_table_where_expected():
    ray = Ray.make((0, 0, 1.2), (1.0, 0.0, -0.5))
    point, distance = intersect_plane(ray, (0, 0, 0.7), (0, 0, 1))
    assert point == pytest.approx((1.0, 0.0, 0.7))
    assert distance == pytest.approx(np.hypot(1.0, 0.5))


def test_parallel_and_backward_planes_are_refused():
    with pytest.raises(GeometryError, match="parallel"):
        intersect_plane(Ray.make((0, 0, 1), (1, 0, 0)), (0, 0, 0.7), (0, 0, 1))
    with pytest.raises(GeometryError, match="behind"):
        intersect_plane(Ray.make((0, 0, 1), (1, 0, 0.2)), (0, 0, 0.7), (0, 0, 1))


def test_the_top_of_an_object_from_the_ray_through_its_top():
    camera = np.array([0.0, 0.0, 1.2])
    top = np.array([1.0, 0.1, 0.9])
    ray = Ray.make(camera, top - camera)
    assert height_on_vertical(ray, (1.0, 0.1, 0.7)) == pytest.approx(0.2)


def test_two_views_triangulate_the_point():
    point = np.array([1.5, 0.2, 0.75])
    a, b = np.array([0.0, 0.0, 1.2]), np.array([0.0, 0.1, 1.2])
    result = triangulate(Ray.make(a, point - a), Ray.make(b, point - b))
    assert result.point == pytest.approx(point)
    assert result.gap_m == pytest.approx(0.0, abs=1e-12)


def test_no_baseline_no_triangulation():
    with pytest.raises(GeometryError, match="baseline"):
        triangulate(Ray.make((0, 0, 1), (1, 0, 0)), Ray.make((0, 0, 1), (1, 0, 0)))


@pytest.mark.parametrize("origin, direction", [((0, 0, np.nan), (1, 0, 0)), ((0, 0, 0), (0, 0, 0)), ((0, 0), (1, 0))])
def test_malformed_rays_are_refused(origin, direction):
    with pytest.raises(GeometryError):
        Ray.make(origin, direction)
