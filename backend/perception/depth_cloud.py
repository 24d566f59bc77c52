"""A dense depth map as a coloured point cloud in the odometry frame, for the 3D view.

    cloud = depth_cloud(frame, depth_map_m, stride_px=4, max_range_m=4.0)
    cloud.points_odom_m   # (N, 3) float32, z up
    cloud.colors_rgb      # (N, 3) uint8, the frame's colours at those pixels

Only a dense estimator (Depth Anything V2) gives a map; the geometric ones measure the target alone.
Pixels are sampled every `stride_px` (a 320x240 frame at stride 4 gives at most 4800 points); depths that
are not finite, not positive or beyond `max_range_m` are left out. Each point is placed with the camera
and base pose of the frame's capture time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.errors import DepthCloudError
from robot_adapters.interface import CameraFrame


@dataclass(frozen=True)
class DepthCloud:
    camera: str
    capture_time_s: float
    points_odom_m: NDArray[np.float32]
    colors_rgb: NDArray[np.uint8]


def depth_cloud(frame: CameraFrame, depth_map_m: np.ndarray, stride_px: int, max_range_m: float) -> DepthCloud:
    """Back-project every `stride_px`-th pixel of `depth_map_m` (depth Z along the optical axis)."""
    depth = np.asarray(depth_map_m, dtype=np.float64)
    height, width = frame.image_rgb.shape[:2]
    if depth.shape != (height, width):
        raise DepthCloudError(f"depth map is {depth.shape}, the frame {(height, width)}")
    if stride_px < 1:
        raise DepthCloudError(f"stride_px must be at least 1, got {stride_px}")
    if not max_range_m > 0:
        raise DepthCloudError(f"max_range_m must be positive, got {max_range_m}")
    rows = np.arange(stride_px // 2, height, stride_px)
    cols = np.arange(stride_px // 2, width, stride_px)
    v, u = np.meshgrid(rows, cols, indexing="ij")
    z = depth[v, u]
    keep = np.isfinite(z) & (z > 0) & (z <= max_range_m)
    u, v, z = u[keep], v[keep], z[keep]
    # Pixel indices are pixel centres in the intrinsics' convention.
    normalized = frame.intrinsics.pixel_to_normalized(np.stack([u, v], axis=-1).astype(float))
    camera_points = np.concatenate([normalized * z[:, None], z[:, None]], axis=-1)
    T = frame.T_odom_camera()
    odom = camera_points @ T[:3, :3].T + T[:3, 3]
    return DepthCloud(
        camera=frame.camera,
        capture_time_s=frame.capture_time_s,
        points_odom_m=odom.astype(np.float32),
        colors_rgb=np.asarray(frame.image_rgb, dtype=np.uint8)[v, u],
    )
