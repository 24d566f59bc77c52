"""Pixel + depth <-> point in the robot's base frame (thesis eq. 4.1-4.9): the one home of the image
conventions, so that every detector box, click and edge sample is turned into a ray the same way.

Two pixel conventions meet here:
- *image points* (boxes, clicks, edge samples) are corner-based: the top-left corner of the image is
  (0, 0) and a full-image box is (0, 0, W, H);
- the camera model (`PinholeCamera`, OpenCV's) is centre-based: the centre of the top-left pixel is (0, 0).
An image point is therefore half a pixel further right and down than the same place in camera pixels.

Pure functions: the camera pose `T_base_camera` (optical frame in the base frame, from forward kinematics
at the frame's capture time) is an input.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.geometry.camera import PinholeCamera
from backend.geometry.rays import Ray
from backend.geometry.transforms import apply, invert

IMAGE_TO_CAMERA_PX = -0.5  # image point (corner-based) + this = camera pixel (centre-based)


def image_to_camera_px(points_px: ArrayLike) -> NDArray[np.float64]:
    """Corner-based image points (2,) or (N, 2) -> the camera model's centre-based pixels."""
    return np.asarray(points_px, dtype=float) + IMAGE_TO_CAMERA_PX


def camera_to_image_px(pixels: ArrayLike) -> NDArray[np.float64]:
    """The camera model's centre-based pixels -> corner-based image points."""
    return np.asarray(pixels, dtype=float) - IMAGE_TO_CAMERA_PX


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


def image_ray(camera: PinholeCamera, T_base_camera: ArrayLike, point_px: ArrayLike) -> Ray:
    """The viewing ray through an image point (corner-based), in the base frame."""
    T = np.asarray(T_base_camera, dtype=float)
    return Ray.make(T[:3, 3], T[:3, :3] @ camera.pixel_to_ray(image_to_camera_px(point_px)))


def image_point_at_range(
    camera: PinholeCamera, T_base_camera: ArrayLike, point_px: ArrayLike, range_m: float
) -> NDArray[np.float64]:
    """The base-frame point `range_m` along the ray through an image point (corner-based)."""
    return pixel_range_to_base(camera, T_base_camera, image_to_camera_px(point_px), range_m)


def base_to_image_px(camera: PinholeCamera, T_base_camera: ArrayLike, points_base: ArrayLike) -> NDArray[np.float64]:
    """Where base-frame points appear, as corner-based image points; PointBehindCameraError behind it."""
    return camera_to_image_px(base_to_pixel(camera, T_base_camera, points_base))
