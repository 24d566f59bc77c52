"""The 3D view's geometry: poses from the state feed, clicks meeting frustums and planes (pure numpy)."""

from __future__ import annotations

import math

import numpy as np

from backend.app.schemas import (
    CameraFrameInfo,
    RobotStateMessage,
)
from backend.app.viewer.layout import FRUSTUM_SCALE
from backend.geometry.transforms import planar_transform


def base_pose_matrix(state: RobotStateMessage | None) -> np.ndarray:
    """T_odom_base from a state message's base odometry (identity before the first state)."""
    if state is None:
        return np.eye(4)
    o = state.base_odometry
    return planar_transform(o.get("x_m", 0.0), o.get("y_m", 0.0), o.get("theta_rad", 0.0))


def wxyz_of(rotation: np.ndarray) -> np.ndarray:
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(rotation, dtype=float)[:3, :3]).wxyz


def ray_meets_height(origin: np.ndarray, direction: np.ndarray, z_m: float) -> tuple[float, np.ndarray] | None:
    """Where a ray meets the horizontal plane z = z_m, ahead of its origin: (distance along it, point)."""
    if abs(direction[2]) < 1e-9:
        return None
    t = (z_m - origin[2]) / direction[2]
    if t <= 0:
        return None
    return float(t), origin + t * direction


def frustum_extent(fov_rad: float, aspect: float, scale: float) -> tuple[float, float, float]:
    """Half-width, half-height and depth of the image plane viser draws in a frustum (camera frame).

    viser normalizes the frustum to a fixed volume before scaling it, and draws the image across the
    whole far rectangle (OpenCV axes: x right, y down, z forward).
    """
    y = math.tan(fov_rad / 2.0)
    x = y * aspect
    volume = (x * y * 1.0 / 3.0) ** (1.0 / 3.0)
    return x / volume * scale, y / volume * scale, 1.0 / volume * scale


def pixel_on_frustum(
    T_world_camera: np.ndarray,
    info: CameraFrameInfo,
    fov_rad: float,
    origin: np.ndarray,
    direction: np.ndarray,
    scale: float = FRUSTUM_SCALE,
) -> tuple[float, tuple[float, float]] | None:
    """The pixel of the frustum's image that a world ray hits: (distance along the ray, (u, v)), or None."""
    aspect = info.width_px / info.height_px
    half_w, half_h, depth = frustum_extent(fov_rad, aspect, scale)
    R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
    o, d = R.T @ (origin - t), R.T @ direction
    if abs(d[2]) < 1e-9:
        return None
    s = (depth - o[2]) / d[2]
    if s <= 0:
        return None
    p = o + s * d
    if abs(p[0]) > half_w or abs(p[1]) > half_h:
        return None
    u = (p[0] + half_w) / (2 * half_w) * info.width_px
    v = (p[1] + half_h) / (2 * half_h) * info.height_px
    return float(s), (min(float(u), info.width_px - 0.5), min(float(v), info.height_px - 0.5))


def vertical_fov(info: CameraFrameInfo) -> float:
    return 2.0 * math.atan(info.height_px / (2.0 * info.fy_px))
