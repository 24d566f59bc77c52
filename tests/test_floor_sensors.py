"""Pepper's lasers and sonars as ALMemory gives them (robot_adapters/floor_sensors.py), and onto the map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.config import MappingSettings
from backend.errors import MapError
from backend.geometry.transforms import make_transform, rot_z
from backend.mapping.world_map import WorldMap
from robot_adapters.floor_sensors import (
    FLOOR_KEYS,
    LASER_MOUNTS,
    LASER_NO_RETURN_M,
    LASER_SEGMENTS,
    SONAR_MAX_M,
    FloorScan,
    LaserRay,
    floor_scan_from_memory,
    from_base,
    segment_angle_rad,
    to_base,
)


def memory_values(distance_m: float = LASER_NO_RETURN_M, front_sonar_m: float = SONAR_MAX_M) -> list[float]:
    """Every laser segment's point `distance_m` along it, in its laser's frame, then the sonars."""
    values: list[float] = []
    for _ in LASER_MOUNTS:
        for segment in range(1, LASER_SEGMENTS + 1):
            angle = segment_angle_rad(segment)
            values += [distance_m * math.cos(angle), distance_m * math.sin(angle)]
    return [*values, front_sonar_m, SONAR_MAX_M]


def test_there_are_ninety_laser_keys_and_two_sonar_keys_named_as_naoqi_names_them():
    assert len(FLOOR_KEYS) == 92 and len(set(FLOOR_KEYS)) == 92
    assert FLOOR_KEYS[0] == "Device/SubDeviceList/Platform/LaserSensor/Front/Horizontal/Seg01/X/Sensor/Value"
    assert FLOOR_KEYS[-2:] == (
        "Device/SubDeviceList/Platform/Front/Sonar/Sensor/Value",
        "Device/SubDeviceList/Platform/Back/Sonar/Sensor/Value",
    )


def test_segment_01_is_the_leftmost_and_the_three_lasers_look_ahead_left_and_right():
    assert segment_angle_rad(1) > 0 > segment_angle_rad(LASER_SEGMENTS)
    scan = floor_scan_from_memory(0.0, memory_values(1.0))
    bearings = np.degrees([r.bearing_rad for r in scan.rays])
    assert len(scan.rays) == 45
    assert np.abs(bearings[:15]).max() < 31  # front
    assert 69 < bearings[15:30].min() and bearings[15:30].max() < 132  # left
    assert -132 < bearings[30:].min() and bearings[30:].max() < -69  # right


def test_a_laser_point_goes_from_its_frame_to_the_base_and_back():
    for mount in LASER_MOUNTS.values():
        x, y = to_base(mount, 1.2, -0.3)
        assert from_base(mount, x, y) == pytest.approx((1.2, -0.3))


def test_a_return_beyond_the_lasers_range_means_free_floor_and_a_sonar_beyond_its_range_none():
    scan = floor_scan_from_memory(2.0, memory_values(LASER_NO_RETURN_M))
    assert all(math.isinf(r.range_m) for r in scan.rays) and scan.points_base_xy() == []
    assert scan.sonar_front_m is None and scan.sonar_back_m is None
    near = floor_scan_from_memory(2.0, memory_values(1.0, front_sonar_m=0.9))
    assert all(r.range_m == pytest.approx(1.0, abs=1e-3) for r in near.rays)
    assert near.sonar_front_m == 0.9 and len(near.points_base_xy()) == 45


def test_unreadable_values_drop_their_segment_never_the_scan():
    values = memory_values(1.0)
    values[0], values[3], values[-2] = math.nan, "garbage", math.inf  # type: ignore[call-overload]
    scan = floor_scan_from_memory(0.0, values)
    assert len(scan.rays) == 43 and scan.sonar_front_m is None
    with pytest.raises(ValueError, match="92 floor sensor values"):
        floor_scan_from_memory(0.0, values[:-1])


def wall_scan(distance_m: float, time_s: float = 1.0) -> FloorScan:
    """The front laser's five middle segments see a wall `distance_m` ahead; everything else is free."""
    rays = []
    for segment in range(1, LASER_SEGMENTS + 1):
        angle = segment_angle_rad(segment)
        hit = abs(angle) < math.radians(10)
        rays.append(LaserRay((0.056, 0.0), angle, distance_m / math.cos(angle) if hit else math.inf))
    return FloorScan(time_s, tuple(rays), None, None)


def test_laser_returns_become_obstacles_in_the_odometry_frame():
    world = WorldMap(MappingSettings())
    T_odom_base = make_transform(rot_z(math.pi / 2), (1.0, 2.0, 0.0))  # facing +y in odometry
    assert world.observe_floor(wall_scan(1.0), T_odom_base) == 5
    points = np.array([o.point_odom_m for o in world.snapshot().obstacles])
    assert len(points) >= 2  # five returns 4 degrees apart at 1 m: merged at 5 cm into fewer points
    assert np.allclose(points[:, 1], 2.0 + 1.056, atol=0.01)
    assert np.all(np.abs(points[:, 0] - 1.0) < 0.2)
    assert {o.source for o in world.snapshot().obstacles} == {"lasers"}


def test_what_the_lasers_see_past_is_cleared_but_what_the_arm_protection_found_stays():
    world = WorldMap(MappingSettings())
    here = np.eye(4)
    world.observe_floor(wall_scan(1.0), here)
    world.add_obstacle((0.8, 0.0), "arm protection", 1.0)  # a table top: invisible at the lasers' height
    world.add_obstacle((0.7, 0.02), "security distance", 1.0)
    # The wall was moved back: the lasers now see 2 m of free floor where it stood.
    world.observe_floor(wall_scan(2.0, time_s=2.0), here)
    obstacles = world.snapshot().obstacles
    assert {o.source for o in obstacles} == {"lasers", "arm protection"}
    lasers = np.array([o.point_odom_m for o in obstacles if o.source == "lasers"])
    assert np.all(lasers[:, 0] > 1.9), "the old wall's points were not cleared"


def test_a_bad_base_pose_is_refused_and_the_map_keeps_what_it_had():
    world = WorldMap(MappingSettings())
    world.observe_floor(wall_scan(1.0), np.eye(4))
    before = world.snapshot().obstacles
    bad = np.eye(4)
    bad[0, 3] = math.nan
    with pytest.raises(MapError):
        world.observe_floor(wall_scan(0.5), bad)
    assert world.snapshot().obstacles == before
