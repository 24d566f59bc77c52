"""Metric distance to a detected object from one camera, without learned weights or object knowledge.

The target point is the object's axis at the middle of its box: the point a grasp aims at, and the
one every estimator here reports, so that their errors compare.

- `SupportPlaneDepth`: the ray through the box's bottom centre meets the support plane (a table top
  at a measured height, or the floor) at the object's near side; half the width the box spans there
  moves it to the object's axis, and the ray through the box's top gives the object's height.
  Exact pose, exact plane: errors of millimetres; it degrades with camera tilt errors at range.
- `TwoViewDepth`: the box centres of two looks from known, different camera poses (a base or head
  move between them) are triangulated; it needs no plane, and measures one (`support_height_m`).
- `FusedDepth`: both of the above where each applies, weighed by their uncertainties; the support
  plane it assumes is replaced by the one its two-view looks measure.

Box coordinates are corner-based image points (a full-image box is (0, 0, W, H)); a frame's `ray_base`
turns them into rays (the convention lives in `backend.geometry.mapping`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from backend.errors import DepthError, GeometryError
from backend.geometry.rays import Ray, height_on_vertical, intersect_plane, triangulate
from backend.geometry.transforms import apply, invert
from backend.perception.detection import Detection
from backend.perception.support_plane import SupportPlane
from robot_adapters.interface import CameraFrame

UP = np.array([0.0, 0.0, 1.0])
TARGET_HEIGHT_FRACTION = 0.5  # the point every estimator reports: the object's axis at mid-height
MIN_BASELINE_M = 0.03  # two looks closer than this add nothing over one
ASSUMED_PLANE_UNCERTAINTY_M = 0.5  # a plane assumed, not measured: the floor, or a table up to a metre high
BOX_EDGE_ERROR_FRACTION = 0.05  # one-sigma error of a detected box's bottom edge, of the box height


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


class SupportPlaneDepth:
    """Bottom-centre ray meets the horizontal support plane (a height above the floor, or the shared
    `SupportPlane` estimate, read at each estimate)."""

    name = "support-plane"

    def __init__(
        self,
        support: float | SupportPlane,
        pixel_noise_px: float = 1.0,
        tilt_noise_rad: float = 0.005,
        assumed_uncertainty_m: float = 0.0,
    ) -> None:
        self.support = support if isinstance(support, SupportPlane) else SupportPlane(support)
        self.pixel_noise_px = pixel_noise_px
        self.tilt_noise_rad = tilt_noise_rad
        # Of the plane's height while it is only assumed: 0 when the table's height is known (configured).
        self.assumed_uncertainty_m = assumed_uncertainty_m

    @property
    def support_height_m(self) -> float:
        return self.support.height_m

    @property
    def plane_uncertainty_m(self) -> float:
        return self.support.uncertainty_m if self.support.measured else self.assumed_uncertainty_m

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        x0, y0, x1, y1 = detection.box_xyxy_px
        xc = (x0 + x1) / 2
        bottom_ray = frame.ray_base((xc, y1))
        plane_height_m, plane_uncertainty_m = self.support_height_m, self.plane_uncertainty_m
        try:
            foot, range_to_foot = intersect_plane(bottom_ray, (0.0, 0.0, plane_height_m), UP)
            height = height_on_vertical(frame.ray_base((xc, y0)), foot)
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
        height = height_on_vertical(frame.ray_base((xc, y0)), axis_foot)
        point = axis_foot + UP * height / 2
        camera = frame.T_base_camera[:3, 3]
        distance = float(np.linalg.norm(point - camera))
        # A ray grazing the plane turns small angle errors into large range errors.
        grazing = abs(float(bottom_ray.direction @ UP))
        # A detector's bottom edge is off by a few per cent of the box height (a foot in shadow, a cut
        # anchor), which at close range outweighs the pixel noise.
        edge_error_px = max(self.pixel_noise_px, BOX_EDGE_ERROR_FRACTION * detection.height_px)
        angle_error = self.tilt_noise_rad + edge_error_px / frame.intrinsics.fy_px
        # A plane higher by dh moves the foot dh / grazing along the ray.
        uncertainty = math.hypot(range_to_foot * angle_error, plane_uncertainty_m) / max(grazing, 1e-3)
        return DepthEstimate(point, distance, uncertainty, self.name, height)  # the plane was given, not measured


class TwoViewDepth:
    """Triangulate the box centre from this look and the earlier look with the widest baseline. Where the
    bottom ray meets the object's axis is the height of the plane it stands on: each estimate carries that
    measurement (`support_height_m`)."""

    name = "two-view"

    def __init__(
        self,
        pixel_noise_px: float = 1.5,
        min_baseline_m: float = MIN_BASELINE_M,
        odometry_noise_m: float = 0.01,
    ) -> None:
        self.pixel_noise_px = pixel_noise_px
        self.min_baseline_m = min_baseline_m
        self.odometry_noise_m = odometry_noise_m

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        T_odom_now = frame.base_odometry.T_odom_base()
        camera_now = frame.T_odom_camera()[:3, 3]
        best: tuple[float, Observation] | None = None
        for earlier in history:
            T = earlier.frame.T_odom_camera()
            baseline = float(np.linalg.norm(T[:3, 3] - camera_now))
            if baseline >= self.min_baseline_m and (best is None or baseline > best[0]):
                best = (baseline, earlier)
        if best is None:
            raise DepthError(
                f"two-view depth: no earlier look from at least {self.min_baseline_m * 100:.0f} cm away; "
                "move the base (sideways is best) and look again"
            )
        baseline, earlier = best
        rays = []
        for obs in (earlier, Observation(frame, detection)):
            x0, y0, x1, y1 = obs.detection.box_xyxy_px
            ray = obs.frame.ray_base(((x0 + x1) / 2, (y0 + y1) / 2))
            T = obs.frame.base_odometry.T_odom_base()
            rays.append(Ray.make(apply(T, ray.origin), T[:3, :3] @ ray.direction))
        try:
            result = triangulate(*rays)
        except GeometryError as error:
            raise DepthError(f"two-view depth: {error}") from None
        point_base = apply(invert(T_odom_now), result.point)
        distance = float(np.linalg.norm(point_base - frame.T_base_camera[:3, 3]))
        # Range error of a triangulation: the angular error, magnified by how narrow the ray angle is,
        # and the error of the baseline itself (odometry), as a fraction of it.
        angle_error = self.pixel_noise_px / frame.intrinsics.fx_px
        uncertainty = distance * math.hypot(
            angle_error / max(math.sin(result.angle_rad), 1e-6), self.odometry_noise_m / baseline
        )
        x0, y0, x1, y1 = detection.box_xyxy_px
        bottom = frame.ray_base(((x0 + x1) / 2, y1))
        support = None
        try:  # the bottom ray meets the object's axis at its foot: the support plane's height
            axis_foot = point_base - UP * 10.0
            support = float(axis_foot[2] + height_on_vertical(bottom, axis_foot))
        except GeometryError:
            pass
        return DepthEstimate(point_base, distance, uncertainty, self.name, None, support)


def fuse_estimates(estimates: Sequence[DepthEstimate], camera_m: NDArray[np.float64], method: str) -> DepthEstimate:
    """Inverse-variance mean of estimates of one point, in one base frame."""
    if not estimates:
        raise DepthError("no estimate to fuse")
    weights = np.array([1.0 / max(e.uncertainty_m, 1e-6) ** 2 for e in estimates])
    point = sum(w * e.point_base_m for w, e in zip(weights, estimates, strict=True)) / weights.sum()
    heights = [e.object_height_m for e in estimates if e.object_height_m is not None]
    supports = [e.support_height_m for e in estimates if e.support_height_m is not None]
    return DepthEstimate(
        np.asarray(point, dtype=float),
        float(np.linalg.norm(point - camera_m)),
        float(1.0 / math.sqrt(weights.sum())),
        method,
        heights[0] if heights else None,
        supports[0] if supports else None,
    )


class FusedDepth:
    """Support plane and two views together, each weighed by its uncertainty; either alone when only it applies.

    The plane is `support`: the shared `SupportPlane` estimate (or, standing alone, a height assumed).
    Until it is measured to its `trust_m` an assumed plane's estimates carry a large uncertainty
    (ASSUMED_PLANE_UNCERTAINTY_M of plane height) and are not used beside two views. The look's own
    triangulation measures the plane too, and counts at once for this estimate (the owner of `support`
    adds it for the next). A plane estimate that disagrees with the two views (beyond `gate_sigmas`) is
    dropped: the object does not stand on that plane.
    """

    name = "fused"

    def __init__(
        self,
        support: float | SupportPlane = 0.0,
        pixel_noise_px: float = 1.5,
        tilt_noise_rad: float = math.radians(1.0),
        odometry_noise_m: float = 0.01,
        gate_sigmas: float = 3.0,
    ) -> None:
        self.support = support if isinstance(support, SupportPlane) else SupportPlane(support)
        self.pixel_noise_px = pixel_noise_px
        self.tilt_noise_rad = tilt_noise_rad
        self.two_view = TwoViewDepth(pixel_noise_px, odometry_noise_m=odometry_noise_m)
        self.gate_sigmas = gate_sigmas

    @property
    def support_height_m(self) -> float:
        return self.support.height_m

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        reasons: list[str] = []
        triangulated = planar = None
        if history:
            try:
                triangulated = self.two_view.estimate(frame, detection, history)
            except DepthError as error:
                reasons.append(str(error))
        plane = self.support
        if triangulated is not None and triangulated.support_height_m is not None:
            plane = plane.with_measurement(triangulated.support_height_m, triangulated.uncertainty_m)
        try:
            planar = SupportPlaneDepth(
                plane, self.pixel_noise_px, self.tilt_noise_rad, ASSUMED_PLANE_UNCERTAINTY_M
            ).estimate(frame, detection)
        except DepthError as error:
            reasons.append(str(error))
        if triangulated is None and planar is None:
            raise DepthError("fused depth: " + "; ".join(reasons))
        if triangulated is None or planar is None:
            return triangulated or planar  # type: ignore[return-value]
        if not plane.measured:  # an assumed plane is a guess, not a measurement: the two views alone
            return triangulated
        gap = float(np.linalg.norm(triangulated.point_base_m - planar.point_base_m))
        if gap > self.gate_sigmas * math.hypot(triangulated.uncertainty_m, planar.uncertainty_m):
            return triangulated  # the object does not stand on the plane measured before
        return fuse_estimates([triangulated, planar], frame.T_base_camera[:3, 3], self.name)


class CalibratedDepth:
    """Another estimator's distance corrected per camera: scale * distance + offset, along the same ray."""

    def __init__(self, inner: DepthEstimator, scale: float = 1.0, offset_m: float = 0.0) -> None:
        if not (math.isfinite(scale) and scale > 0 and math.isfinite(offset_m)):
            raise DepthError(f"a depth calibration needs a positive scale and a finite offset, got {scale}, {offset_m}")
        self.inner = inner
        self.name = inner.name
        self.scale = scale
        self.offset_m = offset_m

    @property
    def has_dense(self) -> bool:
        return callable(getattr(self.inner, "dense", None))

    def dense(self, frame: CameraFrame) -> np.ndarray:
        """The inner estimator's dense depth Z, with the calibration applied to each pixel's ray distance."""
        if not self.has_dense:
            raise DepthError(f"{self.name} measures the target only: it has no dense depth map")
        depth = np.asarray(self.inner.dense(frame), dtype=np.float32)
        if self.scale == 1.0 and self.offset_m == 0.0:
            return depth
        height, width = depth.shape
        v, u = np.mgrid[0:height, 0:width]
        xy = frame.intrinsics.pixel_to_normalized(np.stack([u.ravel(), v.ravel()], axis=-1).astype(float))
        ray_length = np.sqrt(1.0 + (xy**2).sum(axis=-1)).reshape(height, width)  # distance per unit of Z
        # scale * distance + offset along each ray, as `estimate` does, expressed back as Z.
        return np.maximum(self.scale * depth + self.offset_m / ray_length, 0.0).astype(np.float32)

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        raw = self.inner.estimate(frame, detection, history)
        if self.scale == 1.0 and self.offset_m == 0.0:
            return raw
        distance = self.scale * raw.distance_m + self.offset_m
        if distance <= 0:
            raise DepthError(f"the calibrated distance is {distance:.3f} m: the calibration does not fit this range")
        camera = frame.T_base_camera[:3, 3]
        point = camera + (raw.point_base_m - camera) * (distance / raw.distance_m)
        return DepthEstimate(
            point,
            distance,
            raw.uncertainty_m * self.scale,
            raw.method,
            raw.object_height_m,
            raw.support_height_m,
        )
