"""Pixel + depth <-> point in the robot's base frame (thesis eq. 4.1-4.9).

Pure functions: the camera pose `T_base_camera` (optical frame in the base
frame, from forward kinematics at the frame's capture time) is an input.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.geometry.camera import PinholeCamera
from backend.geometry.transforms import apply, invert


def pixel_to_base(
    camera: PinholeCamera, T_base_camera: ArrayLike, pixels: ArrayLike, depth_m: ArrayLike
) -> NDArray[np.float64]:
    """Pixel (u, v) seen at depth Z (optical axis) -> point in the base frame."""
    return apply(T_base_camera, camera.deproject(pixels, depth_m))


def pixel_range_to_base(
    camera: PinholeCamera, T_base_camera: ArrayLike, pixels: ArrayLike, range_m: ArrayLike
) -> NDArray[np.float64]:
    """Pixel seen at a distance along its viewing ray -> point in the base frame."""
    return apply(T_base_camera, camera.deproject_range(pixels, range_m))


def base_to_camera(T_base_camera: ArrayLike, points_base: ArrayLike) -> NDArray[np.float64]:
    return apply(invert(T_base_camera), points_base)


def base_to_pixel(camera: PinholeCamera, T_base_camera: ArrayLike, points_base: ArrayLike) -> NDArray[np.float64]:
    """Point in the base frame -> pixel; raises PointBehindCameraError if it is behind the camera."""
    return camera.project(base_to_camera(T_base_camera, points_base))


def depth_of(T_base_camera: ArrayLike, points_base: ArrayLike) -> NDArray[np.float64]:
    """Depth Z (along the optical axis) of base-frame points."""
    return base_to_camera(T_base_camera, points_base)[..., 2]
