"""Fuse repeated looks at a static target into one position in the odometry frame.

Each look (a depth estimate, in the base frame of the frame it came from) is moved into the
odometry frame with the base pose at capture time, then fused by inverse-variance weighting. The
track's own uncertainty grows with the distance the base has driven since (odometry drifts), a look
far outside the combined uncertainty is refused as an outlier, and a run of refusals means the track
was wrong (or the object moved): it restarts from the newest look.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from backend.geometry.transforms import apply, invert
from backend.perception.depth import DepthEstimate
from robot_adapters.interface import BasePose


@dataclass(frozen=True)
class TrackSettings:
    gate_sigmas: float = 3.0
    min_uncertainty_m: float = 0.005  # no look is trusted beyond this
    odometry_drift_per_m: float = 0.02  # uncertainty added per metre the base drives
    restart_after_refusals: int = 3


@dataclass
class TargetTrack:
    settings: TrackSettings = field(default_factory=TrackSettings)
    point_odom_m: NDArray[np.float64] | None = None
    variance_m2: float = math.inf
    looks: int = 0
    refusals: int = 0
    _last_pose: BasePose | None = None
    _travelled_m: float = 0.0

    @property
    def uncertainty_m(self) -> float:
        return math.sqrt(self.variance_m2)

    def _drive(self, pose: BasePose) -> None:
        if self._last_pose is not None:
            self._travelled_m += math.hypot(pose.x_m - self._last_pose.x_m, pose.y_m - self._last_pose.y_m)
        self._last_pose = pose

    def _travelled_since(self, pose: BasePose) -> float:
        if self._last_pose is None:
            return self._travelled_m
        return self._travelled_m + math.hypot(pose.x_m - self._last_pose.x_m, pose.y_m - self._last_pose.y_m)

    def gate_m(self, estimate: DepthEstimate, base_odometry: BasePose) -> float:
        """How far from the track a look may land and still be this target (3 sigma of both, drift included)."""
        drift = self.settings.odometry_drift_per_m * self._travelled_since(base_odometry)
        sigma = max(estimate.uncertainty_m, self.settings.min_uncertainty_m)
        return self.settings.gate_sigmas * math.sqrt(self.variance_m2 + drift * drift + sigma * sigma)

    def gap_m(self, estimate: DepthEstimate, base_odometry: BasePose) -> float:
        """How far this look lands from the track, in metres (inf while the track is empty)."""
        if self.point_odom_m is None:
            return math.inf
        point = apply(base_odometry.T_odom_base(), estimate.point_base_m)
        return float(np.linalg.norm(point - self.point_odom_m))

    def agrees(self, estimate: DepthEstimate, base_odometry: BasePose, floor_m: float = 0.0) -> bool:
        """Whether the look is within the gate (or `floor_m`, if wider): an empty track agrees with anything."""
        if self.point_odom_m is None:
            return True
        return self.gap_m(estimate, base_odometry) <= max(self.gate_m(estimate, base_odometry), floor_m)

    def update(self, estimate: DepthEstimate, base_odometry: BasePose) -> bool:
        """Add a look taken with the base at `base_odometry`; False when it was refused as an outlier."""
        if self.point_odom_m is None:
            self._drive(base_odometry)
            self._restart(*self._in_odom(estimate, base_odometry))
            return True
        accepted = self.agrees(estimate, base_odometry)
        self._drive(base_odometry)
        point, variance = self._in_odom(estimate, base_odometry)
        drift = self.settings.odometry_drift_per_m * self._travelled_m
        track_variance = self.variance_m2 + drift * drift
        self._travelled_m = 0.0
        if not accepted:
            self.refusals += 1
            self.variance_m2 = track_variance
            if self.refusals >= self.settings.restart_after_refusals:
                self._restart(point, variance)
                return True
            return False
        weight = track_variance / (track_variance + variance)
        self.point_odom_m = self.point_odom_m + weight * (point - self.point_odom_m)
        self.variance_m2 = track_variance * variance / (track_variance + variance)
        self.looks += 1
        self.refusals = 0
        return True

    def restart(self, estimate: DepthEstimate, base_odometry: BasePose) -> None:
        """Start again from this look alone: it supersedes the earlier ones (e.g. a closer, better camera)."""
        self._drive(base_odometry)
        self._restart(*self._in_odom(estimate, base_odometry))

    def _in_odom(self, estimate: DepthEstimate, base_odometry: BasePose) -> tuple[NDArray[np.float64], float]:
        """The look's point in the odometry frame and its variance (never below the floor)."""
        sigma = max(estimate.uncertainty_m, self.settings.min_uncertainty_m)
        return apply(base_odometry.T_odom_base(), estimate.point_base_m), sigma * sigma

    def _restart(self, point: NDArray[np.float64], variance: float) -> None:
        self.point_odom_m = point
        self.variance_m2 = variance
        self.looks = 1
        self.refusals = 0
        self._travelled_m = 0.0

    def in_base(self, base_odometry: BasePose) -> NDArray[np.float64]:
        """The fused target in the base frame of a robot now at `base_odometry`."""
        if self.point_odom_m is None:
            raise ValueError("the track has no look yet")
        return apply(invert(base_odometry.T_odom_base()), self.point_odom_m)
