"""The simulated Pepper's lasers and sonars: their ALMemory values (`floor_sensors.FLOOR_KEYS`, in order) cast
as rays into the world from the mounts `robot_adapters/floor_sensors.py` gives, a new set every
LASER_PERIOD_S of robot time, as the lasers refresh.

Owned by the adapter and called under its lock.
"""

from __future__ import annotations

import math

import numpy as np

from robot_adapters import floor_sensors
from robot_adapters.sim.world import SimWorld


class FloorReadings:
    def __init__(self, world: SimWorld) -> None:
        self._world = world
        self._values: tuple[float, list[float]] | None = None  # (robot time, FLOOR_KEYS values)

    @property
    def read_at_s(self) -> float:
        """The robot time of the values last read."""
        return self._values[0]

    def values_at(self, time_s: float) -> list[float]:
        """The values at robot time `time_s`: the last set read, until the lasers refresh."""
        cached = self._values
        if cached is not None and time_s - cached[0] < floor_sensors.LASER_PERIOD_S - 1e-9:
            return list(cached[1])
        values = self._world.run(self._read_floor_sensors)
        self._values = (time_s, values)
        return list(values)

    def _read_floor_sensors(self) -> list[float]:
        fs = floor_sensors
        origins, directions, sonar_rays = [], [], []
        for mount in fs.LASER_MOUNTS.values():
            for segment in range(1, fs.LASER_SEGMENTS + 1):
                angle = mount.yaw_rad + fs.segment_angle_rad(segment)
                origins.append((mount.x_m, mount.y_m, mount.z_m))
                directions.append((math.cos(angle), math.sin(angle), 0.0))
        half_cone = fs.SONAR_CONE_RAD / 2 * 0.8  # rays just inside the cone's edge
        for mount in fs.SONAR_MOUNTS.values():
            # The cone sampled by a fan of rays, level and along the sonar's upward tilt (the lower half of
            # the cone, which would meet the floor, is left out: the echo of the floor is filtered on the
            # robot); the sonar reports the nearest echo.
            for yaw in (-half_cone, 0.0, half_cone):
                for pitch in (0.0, mount.pitch_up_rad):
                    sonar_rays.append(len(origins))
                    a, c = mount.yaw_rad + yaw, math.cos(pitch)
                    origins.append((mount.x_m, mount.y_m, mount.z_m))
                    directions.append((c * math.cos(a), c * math.sin(a), math.sin(pitch)))
        distances = self._world.ray_distances(np.array(origins), np.array(directions), fs.LASER_NO_RETURN_M)
        values: list[float] = []
        for i in range(len(fs.LASER_MOUNTS)):
            for segment in range(1, fs.LASER_SEGMENTS + 1):
                d = distances[i * fs.LASER_SEGMENTS + segment - 1]
                d = fs.LASER_NO_RETURN_M if not math.isfinite(d) else float(d)
                angle = fs.segment_angle_rad(segment)
                values += [d * math.cos(angle), d * math.sin(angle)]  # in the laser's own frame
        for k in range(len(fs.SONAR_MOUNTS)):
            echo = float(np.min(distances[sonar_rays[6 * k : 6 * k + 6]]))
            if not math.isfinite(echo) or echo >= fs.SONAR_MAX_M:
                values.append(fs.SONAR_MAX_M)  # nothing within range
            else:
                values.append(max(fs.SONAR_MIN_M, round(echo / fs.SONAR_RESOLUTION_M) * fs.SONAR_RESOLUTION_M))
        return values
