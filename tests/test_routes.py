"""The base's route around mapped obstacles (backend/mapping/routes.py), in the base frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.mapping.routes import is_clear, route_around, segment_distances

CLEARANCE_M = 0.4


def test_a_clear_way_is_straight():
    assert route_around((2.0, 0.0), [(1.0, 1.0), (1.0, -1.0)], CLEARANCE_M) == [(2.0, 0.0)]
    assert route_around((2.0, 0.0), np.empty((0, 2)), CLEARANCE_M) == [(2.0, 0.0)]


def test_an_obstacle_on_the_way_is_passed_through_one_waypoint_on_its_far_side():
    leg = (1.0, 0.1)  # a chair leg a little left of the straight line
    route = route_around((2.0, 0.0), [leg], CLEARANCE_M)
    assert len(route) == 2 and route[-1] == (2.0, 0.0)
    waypoint = np.array(route[0])
    assert waypoint[1] < 0  # round it on the side it leaves more room
    for a, b in ((np.zeros(2), waypoint), (waypoint, np.array(route[-1]))):
        assert segment_distances(a, b, np.array([leg])).min() >= CLEARANCE_M - 1e-9


def test_obstacles_by_the_goal_or_by_the_start_are_not_the_routes_business():
    # The table's legs at the stand-off, and the wall the base stands beside now.
    assert route_around((2.0, 0.0), [(2.2, 0.25), (0.1, 0.3)], CLEARANCE_M) == [(2.0, 0.0)]


def test_a_wall_across_the_way_with_no_gap_leaves_the_straight_line_to_the_security_distance():
    wall = [(1.0, y) for y in np.linspace(-2.0, 2.0, 81)]
    assert route_around((2.0, 0.0), wall, CLEARANCE_M) == [(2.0, 0.0)]
    assert not is_clear((0.0, 0.0), (2.0, 0.0), wall, CLEARANCE_M)


def test_a_gap_wide_enough_is_found():
    wall = [(1.0, y) for y in np.linspace(-2.0, 2.0, 81) if not 0.2 < y < 1.3]
    route = route_around((2.0, 0.0), wall, CLEARANCE_M)
    assert len(route) == 2 and 0.55 < route[0][1] < 0.95  # through the gap's middle, 0.2-1.3 m to the left


def test_non_finite_input_is_refused():
    with pytest.raises(ValueError, match="finite"):
        route_around((math.nan, 0.0), [(1.0, 0.0)], CLEARANCE_M)
    with pytest.raises(ValueError, match="finite"):
        route_around((2.0, 0.0), [(1.0, math.inf)], CLEARANCE_M)
