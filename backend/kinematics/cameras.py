"""Where Pepper's cameras are and what they see: pose by forward kinematics, intrinsics by FOV."""

from __future__ import annotations

from collections.abc import Mapping

from backend.config import CameraSettings
from backend.errors import GeometryError
from backend.geometry.camera import PinholeCamera
from backend.geometry.transforms import Matrix
from backend.kinematics.urdf_model import RobotModel
from backend.pepper import CAMERA_OPTICAL_FRAMES


def optical_frame(camera: str) -> str:
    try:
        return CAMERA_OPTICAL_FRAMES[camera]
    except KeyError:
        raise GeometryError(f"unknown camera {camera!r}: use {' or '.join(CAMERA_OPTICAL_FRAMES)}") from None


def T_base_camera(model: RobotModel, camera: str, joints: Mapping[str, float]) -> Matrix:
    """Optical frame of `camera` in the base frame at these joint angles (head, hip, knee...)."""
    frame = optical_frame(camera)
    return model.fk(frame, joints)


def default_camera_model(
    settings: CameraSettings | None = None, width_px: int | None = None, height_px: int | None = None
) -> PinholeCamera:
    """Ideal intrinsics from the documented FOV; real robots should be calibrated instead."""
    s = settings or CameraSettings()
    return PinholeCamera.from_fov(width_px or s.width_px, height_px or s.height_px, s.hfov_deg, s.vfov_deg)
