"""Pepper's floor-level sensors, as NAOqi exposes them in ALMemory: three horizontal lasers and two sonars.

Facts, with their sources:

- Three "surroundings" laser line generators (front, left, right), read by cameras at 6.66 Hz per laser,
  each covering a 60 degree beam, 0.30 m below KneePitch (Aldebaran, "Pepper - Lasers", NAOqi 2.0 docs).
  KneePitch is 0.334 m above the floor (our URDF), so the lasers sweep about 3 cm above it.
- Each laser reports 15 segments as ALMemory keys
  `Device/SubDeviceList/Platform/LaserSensor/{Front,Left,Right}/Horizontal/SegNN/{X,Y}/Sensor/Value`:
  the obstacle point of the segment in that laser's frame, metres; segment 01 is the leftmost (naoqi_driver's
  laser converter reads them so, and maps each laser's frame to base_footprint with the offsets and turns in
  LASER_MOUNTS).
- Two sonars, front and back, `Device/SubDeviceList/Platform/{Front,Back}/Sonar/Sensor/Value` (metres):
  detection 0.15-6.45 m, operational 0.15-2.5 m, a 60 degree cone, 0.03 m resolution; the front one 0.0699 m
  ahead of and 0.1023 m below KneePitch, tilted 18.5 degrees up, the back one 0.0718 m behind and 0.0534 m
  below, tilted 12 degrees up (Aldebaran, "Pepper - Sonars").

What NAOqi does not document, and is our choice: the laser's useful range (we keep returns within
LASER_RANGE_M, the range naoqi_driver's laser scan keeps by default) and the value of a segment that sees
nothing (the virtual Pepper reports the point LASER_NO_RETURN_M along the segment).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LASER_SEGMENTS = 15
LASER_BEAM_RAD = math.radians(60.0)
LASER_PERIOD_S = 1 / 6.66
LASER_HEIGHT_M = 0.334 - 0.30
LASER_RANGE_M = 3.0
LASER_NO_RETURN_M = 5.0
SONAR_MIN_M, SONAR_MAX_M = 0.15, 6.45
SONAR_CONE_RAD = math.radians(60.0)
SONAR_RESOLUTION_M = 0.03


@dataclass(frozen=True)
class Mount:
    """A sensor's frame in base_footprint: origin (x, y, z) in metres, yaw, and upward tilt."""

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    pitch_up_rad: float = 0.0


LASER_MOUNTS = {
    "Front": Mount(0.056, 0.0, LASER_HEIGHT_M, 0.0),
    "Left": Mount(-0.018, 0.090, LASER_HEIGHT_M, 1.757),
    "Right": Mount(-0.018, -0.090, LASER_HEIGHT_M, -1.757),
}
SONAR_MOUNTS = {
    "Front": Mount(0.0699, 0.0, 0.334 - 0.1023, 0.0, math.radians(18.5)),
    "Back": Mount(-0.0718, 0.0, 0.334 - 0.0534, math.pi, math.radians(12.0)),
}


def laser_key(laser: str, segment: int, axis: str) -> str:
    return f"Device/SubDeviceList/Platform/LaserSensor/{laser}/Horizontal/Seg{segment:02d}/{axis}/Sensor/Value"


def sonar_key(sonar: str) -> str:
    return f"Device/SubDeviceList/Platform/{sonar}/Sonar/Sensor/Value"


# The keys in the order `floor_scan_from_memory` reads them (one ALMemory.getListData).
LASER_KEYS = tuple(
    laser_key(laser, segment, axis)
    for laser in LASER_MOUNTS
    for segment in range(1, LASER_SEGMENTS + 1)
    for axis in ("X", "Y")
)
SONAR_KEYS = tuple(sonar_key(s) for s in SONAR_MOUNTS)
FLOOR_KEYS = LASER_KEYS + SONAR_KEYS


def segment_angle_rad(segment: int) -> float:
    """A segment's direction in its laser's frame: 01 the leftmost, 15 the rightmost."""
    step = LASER_BEAM_RAD / LASER_SEGMENTS
    return LASER_BEAM_RAD / 2 - (segment - 0.5) * step


def to_base(mount: Mount, x_m: float, y_m: float) -> tuple[float, float]:
    c, s = math.cos(mount.yaw_rad), math.sin(mount.yaw_rad)
    return mount.x_m + c * x_m - s * y_m, mount.y_m + s * x_m + c * y_m


def from_base(mount: Mount, x_m: float, y_m: float) -> tuple[float, float]:
    dx, dy = x_m - mount.x_m, y_m - mount.y_m
    c, s = math.cos(mount.yaw_rad), math.sin(mount.yaw_rad)
    return c * dx + s * dy, -s * dx + c * dy


@dataclass(frozen=True)
class LaserRay:
    """One laser segment's reading, in base_footprint: from `origin_xy_m` along `bearing_rad`, the first
    return at `range_m` (inf: nothing within LASER_RANGE_M, so the floor is free that far)."""

    origin_xy_m: tuple[float, float]
    bearing_rad: float
    range_m: float

    def point_xy_m(self) -> tuple[float, float]:
        x, y = self.origin_xy_m
        return x + self.range_m * math.cos(self.bearing_rad), y + self.range_m * math.sin(self.bearing_rad)


@dataclass(frozen=True)
class FloorScan:
    """What the floor-level sensors saw at one moment, in base_footprint (x forward, y left), metres."""

    time_s: float
    rays: tuple[LaserRay, ...]  # the segments whose values were readable
    sonar_front_m: float | None  # None: nothing within the sonar's detection range
    sonar_back_m: float | None

    def points_base_xy(self) -> list[tuple[float, float]]:
        """The laser returns: points of whatever stands on the floor."""
        return [ray.point_xy_m() for ray in self.rays if math.isfinite(ray.range_m)]


SEGMENT_WIDTH_RAD = LASER_BEAM_RAD / LASER_SEGMENTS


def floor_scan_from_memory(time_s: float, values: list[float]) -> FloorScan:
    """A FloorScan from the values of FLOOR_KEYS, in that order (what a real or virtual Pepper's ALMemory
    answers). A value that is not a finite number drops its segment (or sonar), never the scan."""
    if len(values) != len(FLOOR_KEYS):
        raise ValueError(f"{len(FLOOR_KEYS)} floor sensor values expected, got {len(values)}")
    numbers = np.array([_number(v) for v in values], dtype=float)
    rays = []
    for i, mount in enumerate(LASER_MOUNTS.values()):
        pairs = numbers[i * 2 * LASER_SEGMENTS : (i + 1) * 2 * LASER_SEGMENTS].reshape(LASER_SEGMENTS, 2)
        for x, y in pairs:
            distance = math.hypot(x, y)
            if not (math.isfinite(distance) and distance > 0.0):
                continue
            bearing = mount.yaw_rad + math.atan2(y, x)  # the point's own direction: its segment's
            rays.append(
                LaserRay(
                    (mount.x_m, mount.y_m),
                    math.atan2(math.sin(bearing), math.cos(bearing)),
                    round(distance, 4) if distance <= LASER_RANGE_M else math.inf,
                )
            )
    front, back = (float(v) for v in numbers[len(LASER_KEYS) :])
    return FloorScan(float(time_s), tuple(rays), _sonar(front), _sonar(back))


def _number(value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _sonar(value: float) -> float | None:
    return value if math.isfinite(value) and SONAR_MIN_M <= value < SONAR_MAX_M else None
