"""Rigid transforms as 4x4 homogeneous matrices (numpy, no I/O).

Naming: `T_a_b` maps points expressed in frame b into frame a, so
`T_a_c = T_a_b @ T_b_c` (thesis eq. 4.5-4.8) and `p_a = T_a_b @ p_b` (eq. 4.9).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Matrix = NDArray[np.float64]


def rot_x(angle_rad: float) -> Matrix:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> Matrix:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> Matrix:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Matrix:
    """URDF convention: fixed-axis roll about x, then pitch about y, then yaw about z."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def matrix_to_rpy(rotation: ArrayLike) -> tuple[float, float, float]:
    r = np.asarray(rotation, dtype=float)
    pitch = float(np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0])))
    if abs(np.cos(pitch)) < 1e-9:  # gimbal lock: put everything in yaw
        return 0.0, pitch, float(np.arctan2(-r[0, 1], r[1, 1]))
    return float(np.arctan2(r[2, 1], r[2, 2])), pitch, float(np.arctan2(r[1, 0], r[0, 0]))


def axis_angle_to_matrix(axis: ArrayLike, angle_rad: float) -> Matrix:
    """Rodrigues' formula; `axis` need not be normalised but must not be zero."""
    k = np.asarray(axis, dtype=float)
    norm = np.linalg.norm(k)
    if norm == 0.0:
        raise ValueError("rotation axis must not be the zero vector")
    kx, ky, kz = k / norm
    skew = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + np.sin(angle_rad) * skew + (1.0 - np.cos(angle_rad)) * (skew @ skew)


def matrix_to_quaternion_xyzw(rotation: ArrayLike) -> tuple[float, float, float, float]:
    r = np.asarray(rotation, dtype=float)
    trace = np.trace(r)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = np.empty(3)
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
        w = (r[k, j] - r[j, k]) / s
        x, y, z = q
    return float(x), float(y), float(z), float(w)


def quaternion_xyzw_to_matrix(quaternion: ArrayLike) -> Matrix:
    x, y, z, w = np.asarray(quaternion, dtype=float) / np.linalg.norm(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def make_transform(rotation: ArrayLike | None = None, translation: ArrayLike | None = None) -> Matrix:
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = rotation
    if translation is not None:
        t[:3, 3] = translation
    return t


def transform_from_xyz_rpy(xyz: ArrayLike, rpy: ArrayLike) -> Matrix:
    roll, pitch, yaw = np.asarray(rpy, dtype=float)
    return make_transform(rpy_to_matrix(roll, pitch, yaw), xyz)


def planar_transform(x_m: float, y_m: float, yaw_rad: float) -> Matrix:
    """Pose of a frame moved on the floor by (x, y) and turned by yaw about z."""
    return make_transform(rot_z(yaw_rad), (x_m, y_m, 0.0))


def invert(transform: ArrayLike) -> Matrix:
    """Inverse of a rigid transform (uses R^T rather than a general inverse)."""
    t = np.asarray(transform, dtype=float)
    r_t = t[:3, :3].T
    return make_transform(r_t, -r_t @ t[:3, 3])


def apply(transform: ArrayLike, points: ArrayLike) -> Matrix:
    """Map one point (3,) or many points (N, 3) through a transform."""
    t = np.asarray(transform, dtype=float)
    p = np.asarray(points, dtype=float)
    return p @ t[:3, :3].T + t[:3, 3]


def rotation_angle_between(r_a: ArrayLike, r_b: ArrayLike) -> float:
    """Angle of the rotation that takes orientation a to orientation b, in radians."""
    r = np.asarray(r_a, dtype=float).T @ np.asarray(r_b, dtype=float)
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def angle_between_vectors(a: ArrayLike, b: ArrayLike) -> float:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def wrap_angle(angle_rad: float) -> float:
    """The same angle in (-pi, pi]."""
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def planar_compose(pose: tuple[float, float, float], delta: tuple[float, float, float]) -> tuple[float, float, float]:
    """The floor pose (x, y, yaw) reached from `pose` by `delta`, a move expressed in `pose`'s own frame
    (NAOqi's moveTo: translate in the frame the robot has at the start, end turned by the delta's yaw)."""
    x, y, yaw = pose
    dx, dy, dyaw = delta
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(yaw + dyaw)


def planar_between(start: tuple[float, float, float], end: tuple[float, float, float]) -> tuple[float, float, float]:
    """The move, in `start`'s own frame, that takes a robot at `start` to `end` (the inverse of planar_compose)."""
    c, s = math.cos(start[2]), math.sin(start[2])
    dx, dy = end[0] - start[0], end[1] - start[1]
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(end[2] - start[2])
