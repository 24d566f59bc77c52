"""Setpoint generation for the simulated Pepper, run once per control step (pure Python).

Joints: each joint's setpoint walks towards its goal at a capped speed, or
follows a smooth interpolation of a given duration, like ALMotion's 50 Hz
setpoints. Base: a holonomic controller that drives the odometry pose to a
goal with speed and acceleration limits, or holds a commanded velocity.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from backend.geometry.transforms import wrap_angle


@dataclass
class _Trajectory:
    """A smooth move from `start` to `end` over `duration_s` of *trajectory* time, which runs slower than the
    clock while the arm's speed is clipped (NAOqi's arm protection slows the trajectory itself)."""

    start: float
    end: float
    duration_s: float
    elapsed_s: float = 0.0

    def advance(self, dt_s: float) -> float:
        self.elapsed_s += dt_s
        if self.duration_s <= 0:
            return self.end
        s = min(max(self.elapsed_s / self.duration_s, 0.0), 1.0)
        blend = 0.5 - 0.5 * math.cos(math.pi * s)  # zero speed at both ends
        return self.start + (self.end - self.start) * blend

    def done(self) -> bool:
        return self.elapsed_s >= self.duration_s - 1e-9


class JointSetpoints:
    def __init__(self, max_speed_rad_s: Mapping[str, float], initial: Mapping[str, float]) -> None:
        self.max_speed = dict(max_speed_rad_s)
        self.setpoint = dict(initial)
        self.goal = dict(initial)
        self.speed = dict(max_speed_rad_s)
        self.trajectories: dict[str, _Trajectory] = {}

    def head_for(self, goals: Mapping[str, float], fraction_max_speed: float) -> None:
        for name, value in goals.items():
            self.trajectories.pop(name, None)
            self.goal[name] = value
            self.speed[name] = self.max_speed[name] * fraction_max_speed

    def interpolate(self, goals: Mapping[str, float], duration_s: float) -> float:
        """Start smooth moves to `goals`; returns the duration used (stretched if a joint is too slow)."""
        # The cosine blend peaks at pi/2 times the mean speed.
        needed = max(
            (math.pi / 2 * abs(v - self.setpoint[n]) / self.max_speed[n] for n, v in goals.items()), default=0.0
        )
        duration = max(duration_s, needed)
        for name, value in goals.items():
            self.goal[name] = value
            self.trajectories[name] = _Trajectory(self.setpoint[name], value, duration)
        return duration

    def freeze(self, measured: Mapping[str, float], keep: tuple[str, ...] = ()) -> None:
        """Hold where the joints are now: the stop of every joint motion. Joints in `keep` hold their
        command instead (a hand squeezing an object keeps squeezing: held where it is, it would let go)."""
        self.trajectories.clear()
        for name, value in measured.items():
            if name in self.setpoint and name not in keep:
                self.setpoint[name] = value
                self.goal[name] = value

    def step(self, dt_s: float, speed_share: Mapping[str, float] | None = None) -> dict[str, float]:
        """One control step; `speed_share` slows some joints to a share of their speed (clipping)."""
        share = speed_share or {}
        for name in self.setpoint:
            dt = dt_s * share.get(name, 1.0)
            trajectory = self.trajectories.get(name)
            if trajectory is not None:
                self.setpoint[name] = trajectory.advance(dt)
                if trajectory.done():
                    del self.trajectories[name]
                continue
            error = self.goal[name] - self.setpoint[name]
            step = self.speed[name] * dt
            self.setpoint[name] = (
                self.goal[name] if abs(error) <= step else self.setpoint[name] + math.copysign(step, error)
            )
        return self.setpoint

    def settled(self, names) -> bool:
        return all(name not in self.trajectories and self.setpoint[name] == self.goal[name] for name in names)


@dataclass
class BaseLimits:
    speed_mps: float
    yaw_rate_rad_s: float
    accel_mps2: float
    yaw_accel_rad_s2: float
    position_tolerance_m: float
    yaw_tolerance_rad: float


class BaseController:
    """Velocity of the base in its own frame, per control step."""

    def __init__(self, limits: BaseLimits) -> None:
        self.limits = limits
        self.velocity = (0.0, 0.0, 0.0)  # vx, vy (robot frame), wz
        self.goal: tuple[float, float, float] | None = None  # odometry frame
        self.commanded: tuple[float, float, float] | None = None  # velocity mode, robot frame
        self.speed_cap_mps: float | None = None  # this move's MaxVelXY

    @property
    def active(self) -> bool:
        return self.goal is not None or self.commanded is not None or any(self.velocity)

    def go_to(self, goal: tuple[float, float, float], speed_mps: float | None = None) -> None:
        """Drive to `goal`, no faster than `speed_mps` (moveTo's MaxVelXY) when given."""
        self.commanded = None
        self.goal = goal
        self.speed_cap_mps = speed_mps

    def drive(self, vx: float, vy: float, wz: float) -> None:
        self.goal = None
        self.commanded = (vx, vy, wz) if (vx or vy or wz) else None

    def halt(self) -> None:
        """Stop at once: Pepper's stopMove."""
        self.goal = None
        self.commanded = None
        self.velocity = (0.0, 0.0, 0.0)

    def at_goal(self, pose: tuple[float, float, float]) -> bool:
        if self.goal is None:
            return True
        dx, dy = self.goal[0] - pose[0], self.goal[1] - pose[1]
        return (
            math.hypot(dx, dy) <= self.limits.position_tolerance_m
            and abs(wrap_angle(self.goal[2] - pose[2])) <= self.limits.yaw_tolerance_rad
        )

    def step(self, pose: tuple[float, float, float], dt_s: float) -> tuple[float, float, float]:
        lim = self.limits
        if self.goal is not None:
            if self.at_goal(pose):
                self.goal = None
                self.velocity = (0.0, 0.0, 0.0)
                return self.velocity
            dx, dy = self.goal[0] - pose[0], self.goal[1] - pose[1]
            distance = math.hypot(dx, dy)
            # Brake in time, and never overshoot within one step.
            cruise = lim.speed_mps if self.speed_cap_mps is None else min(lim.speed_mps, self.speed_cap_mps)
            speed = min(cruise, math.sqrt(2 * lim.accel_mps2 * distance), distance / dt_s)
            c, s = math.cos(pose[2]), math.sin(pose[2])
            vx_w, vy_w = (dx / distance * speed, dy / distance * speed) if distance > 1e-9 else (0.0, 0.0)
            want_vx, want_vy = c * vx_w + s * vy_w, -s * vx_w + c * vy_w
            yaw_error = wrap_angle(self.goal[2] - pose[2])
            yaw_rate = min(
                lim.yaw_rate_rad_s, math.sqrt(2 * lim.yaw_accel_rad_s2 * abs(yaw_error)), abs(yaw_error) / dt_s
            )
            want_wz = math.copysign(yaw_rate, yaw_error)
        elif self.commanded is not None:
            want_vx, want_vy, want_wz = self.commanded
        else:
            want_vx = want_vy = want_wz = 0.0
        vx, vy, wz = self.velocity
        dv = lim.accel_mps2 * dt_s
        dw = lim.yaw_accel_rad_s2 * dt_s
        self.velocity = (
            vx + min(max(want_vx - vx, -dv), dv),
            vy + min(max(want_vy - vy, -dv), dv),
            wz + min(max(want_wz - wz, -dw), dw),
        )
        return self.velocity


def integrate_pose(pose: tuple[float, float, float], velocity, dt_s: float) -> tuple[float, float, float]:
    """Move a planar pose by a robot-frame velocity for dt (exact for constant velocity over a short step)."""
    x, y, theta = pose
    vx, vy, wz = velocity
    mid = theta + wz * dt_s / 2
    c, s = math.cos(mid), math.sin(mid)
    return (x + (c * vx - s * vy) * dt_s, y + (s * vx + c * vy) * dt_s, wrap_angle(theta + wz * dt_s))
