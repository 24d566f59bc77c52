"""Metric distance to a detected object from one camera, without learned weights or object knowledge.

The target point is the object's axis at the middle of its box: the point a grasp aims at, and the
one every estimator here reports, so that their errors compare.

- `SupportPlaneDepth`: the ray through the box's bottom centre meets the support plane (a table top
  at a measured height, or the floor) at the object's near side; half the width the box spans there
  moves it to the object's axis, and the ray through the box's top gives the object's height.
  Exact pose, exact plane: errors of millimetres; it degrades with camera tilt errors at range.
- `TwoViewDepth`: the box centres of two looks from known, different camera poses (a base or head
  move between them) are triangulated; it needs no plane, and measures one (`support_height_m`).

Box coordinates are corner-based (a full-image box is (0, 0, W, H)); the camera model's pixels are
centre-based, hence the half-pixel shift in `_camera_pixel`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from backend.errors import GeometryError, PepperGraspError
from backend.geometry.rays import Ray, height_on_vertical, intersect_plane, triangulate
from backend.geometry.transforms import apply, invert, planar_transform
from backend.perception.detection import Detection
from robot_adapters.interface import CameraFrame

UP = np.array([0.0, 0.0, 1.0])
MIN_BASELINE_M = 0.03  # two looks closer than this add nothing over one


class DepthError(PepperGraspError):
    """No depth for this detection: the geometry cannot support one (the message says why)."""


@dataclass(frozen=True)
class Observation:
    """One look at the target: the frame (with its pose at capture time) and the target's box in it."""

    frame: CameraFrame
    detection: Detection


@dataclass(frozen=True)
class DepthEstimate:
    point_base_m: NDArray[np.float64]  # target point in the base frame of the frame it was estimated for
    distance_m: float  # from that frame's camera to the point
    uncertainty_m: float  # one standard deviation of the distance
    method: str
    object_height_m: float | None = None
    support_height_m: float | None = None  # height of the plane the object stands on, when measured


class DepthEstimator(Protocol):
    name: str

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        """Depth of the detection in this frame; `history` holds earlier looks for multi-view methods."""
        ...


def _camera_pixel(x_px: float, y_px: float) -> tuple[float, float]:
    return x_px - 0.5, y_px - 0.5


def _ray_in_base(frame: CameraFrame, x_px: float, y_px: float) -> Ray:
    direction_camera = frame.intrinsics.pixel_to_ray(_camera_pixel(x_px, y_px))
    T = frame.T_base_camera
    return Ray.make(T[:3, 3], T[:3, :3] @ direction_camera)


def _T_odom_base(frame: CameraFrame) -> np.ndarray:
    pose = frame.base_odometry
    return planar_transform(pose.x_m, pose.y_m, pose.theta_rad)


class SupportPlaneDepth:
    """Bottom-centre ray meets a horizontal support plane at `support_height_m` above the floor."""

    name = "support-plane"

    def __init__(self, support_height_m: float, pixel_noise_px: float = 1.0, tilt_noise_rad: float = 0.005) -> None:
        if not math.isfinite(support_height_m) or support_height_m < 0:
            raise DepthError(
                f"the support plane height must be a finite height above the floor, got {support_height_m}"
            )
        self.support_height_m = support_height_m
        self.pixel_noise_px = pixel_noise_px
        self.tilt_noise_rad = tilt_noise_rad

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        x0, y0, x1, y1 = detection.box_xyxy_px
        xc = (x0 + x1) / 2
        bottom_ray = _ray_in_base(frame, xc, y1)
        try:
            foot, range_to_foot = intersect_plane(bottom_ray, (0.0, 0.0, self.support_height_m), UP)
            height = height_on_vertical(_ray_in_base(frame, xc, y0), foot)
        except GeometryError as error:
            raise DepthError(f"support-plane depth: {error}") from None
        if height <= 0:
            raise DepthError("support-plane depth: the box's top is not above its bottom on the plane")
        # The box's bottom edge is the object's near side on the plane; its axis lies half the object's
        # width further along the view, and the box width at that range measures the width.
        width_m = detection.width_px * range_to_foot / frame.intrinsics.fx_px
        along = bottom_ray.direction - UP * float(bottom_ray.direction @ UP)
        along /= max(float(np.linalg.norm(along)), 1e-9)
        axis_foot = foot + along * width_m / 2
        height = height_on_vertical(_ray_in_base(frame, xc, y0), axis_foot)
        point = axis_foot + UP * height / 2
        camera = frame.T_base_camera[:3, 3]
        distance = float(np.linalg.norm(point - camera))
        # A ray grazing the plane turns small angle errors into large range errors.
        grazing = abs(float(bottom_ray.direction @ UP))
        angle_error = self.tilt_noise_rad + self.pixel_noise_px / frame.intrinsics.fy_px
        uncertainty = range_to_foot * angle_error / max(grazing, 1e-3)
        return DepthEstimate(point, distance, uncertainty, self.name, height, self.support_height_m)


class TwoViewDepth:
    """Triangulate the box centre from this look and the earlier look with the widest baseline."""

    name = "two-view"

    def __init__(self, pixel_noise_px: float = 1.5, min_baseline_m: float = MIN_BASELINE_M) -> None:
        self.pixel_noise_px = pixel_noise_px
        self.min_baseline_m = min_baseline_m

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        T_odom_now = _T_odom_base(frame)
        camera_now = (T_odom_now @ frame.T_base_camera)[:3, 3]
        best: tuple[float, Observation] | None = None
        for earlier in history:
            T = _T_odom_base(earlier.frame) @ earlier.frame.T_base_camera
            baseline = float(np.linalg.norm(T[:3, 3] - camera_now))
            if baseline >= self.min_baseline_m and (best is None or baseline > best[0]):
                best = (baseline, earlier)
        if best is None:
            raise DepthError(
                f"two-view depth: no earlier look from at least {self.min_baseline_m * 100:.0f} cm away; "
                "move the base (sideways is best) and look again"
            )
        _, earlier = best
        rays = []
        for obs in (earlier, Observation(frame, detection)):
            x0, y0, x1, y1 = obs.detection.box_xyxy_px
            ray = _ray_in_base(obs.frame, (x0 + x1) / 2, (y0 + y1) / 2)
            T = _T_odom_base(obs.frame)
            rays.append(Ray.make(apply(T, ray.origin), T[:3, :3] @ ray.direction))
        try:
            result = triangulate(*rays)
        except GeometryError as error:
            raise DepthError(f"two-view depth: {error}") from None
        point_base = apply(invert(T_odom_now), result.point)
        distance = float(np.linalg.norm(point_base - frame.T_base_camera[:3, 3]))
        # Range error of a triangulation: the angular error, magnified by how narrow the ray angle is.
        angle_error = self.pixel_noise_px / frame.intrinsics.fx_px
        uncertainty = distance * angle_error / max(math.sin(result.angle_rad), 1e-6)
        x0, y0, x1, y1 = detection.box_xyxy_px
        bottom = _ray_in_base(frame, (x0 + x1) / 2, y1)
        support = None
        try:  # the bottom ray meets the object's axis at its foot: the support plane's height
            axis_foot = point_base - UP * 10.0
            support = float(axis_foot[2] + height_on_vertical(bottom, axis_foot))
        except GeometryError:
            pass
        return DepthEstimate(point_base, distance, uncertainty, self.name, None, support)
