"""The simulated Pepper's cameras: which one streams at what size, the camera's own frame clock (a grid of
1/fps, a switch settling first), and a frame exposed as the camera really is and reported as the software
believes it (nominal, or calibrated).

Owned by the adapter: `select`, `next_slot` and `expose` run under its lock, `develop` after it is let go.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from backend.config import SimSettings
from backend.geometry.camera import PinholeCamera
from backend.kinematics.cameras import optical_frame
from backend.kinematics.urdf_model import RobotModel, load_urdf
from backend.pepper import CAMERA_HFOV_DEG, CAMERA_VFOV_DEG, URDF_PATH
from robot_adapters.sim.lens import through_lens, true_intrinsics, true_mounting
from robot_adapters.sim.render_twin import ScenePoses
from robot_adapters.sim.world import SimWorld


@dataclass
class Exposure:
    """A frame at its shutter: drawn already, or the scene's poses there for the render twin to draw."""

    camera: str
    capture_time_s: float
    T_base_camera: np.ndarray
    believed: PinholeCamera  # the intrinsics the software holds
    lens: PinholeCamera  # the camera as it really is
    T_world_camera: np.ndarray
    poses: ScenePoses | None
    image: np.ndarray | None = None
    segmentation: np.ndarray | None = None


class CameraFeed:
    def __init__(
        self, world: SimWorld, settings: SimSettings, calibration: Mapping[str, PinholeCamera] | None = None
    ) -> None:
        self._world = world
        self._settings = settings
        self._calibration = dict(calibration or {})
        self._model: RobotModel = load_urdf(URDF_PATH)
        self.camera = "top"
        self.resolution = (320, 240)
        self._ready_s = 0.0
        self._slot_s = -math.inf  # the camera's clock: the slot of its last frame, on a grid of 1/fps

    @property
    def period_s(self) -> float:
        return 1.0 / self._settings.camera_fps

    def select(self, camera: str, size: tuple[int, int], time_s: float) -> None:
        if (camera, size) != (self.camera, self.resolution):
            self.camera, self.resolution = camera, size
            self._ready_s = time_s + self._settings.camera_switch_s

    def next_slot(self) -> float:
        """When the next frame is due (robot time)."""
        return max(self._ready_s, self._slot_s + self.period_s)

    def expose(self, measured: Mapping[str, float], time_s: float, next_slot: float) -> Exposure:
        """The frame due at `next_slot`, taken now (`time_s`, at or past it) with the joints at `measured`."""
        period = self.period_s
        nominal = PinholeCamera.from_fov(*self.resolution, CAMERA_HFOV_DEG, CAMERA_VFOV_DEG)
        T_base_camera = self._model.fk(optical_frame(self.camera), measured)
        # Rendered as the camera really is; reported as the software believes it (nominal, or calibrated).
        true = self._world.spec.cameras[self.camera]
        T_world_camera = self._world.T_world_base() @ T_base_camera @ true_mounting(true)
        lens = true_intrinsics(nominal, true)
        # The scene at the shutter, drawn after the lock is let go (by the render twin), or drawn now.
        poses = self._world.poses_for_twin()
        image = segmentation = None
        if poses is None:
            image, segmentation = through_lens(lens, lambda pinhole: self._world.render(pinhole, T_world_camera))
        camera, capture_time_s = self.camera, time_s
        believed = self._believed_intrinsics(camera, nominal)
        # The camera runs on its own clock, not the 50 Hz control step: the next frame is due a period after
        # this one's slot (the latest slot passed: a frame not fetched is gone), whenever the step lands.
        missed = max(0, math.floor((capture_time_s - next_slot) / period + 1e-9))
        self._slot_s = next_slot + missed * period
        return Exposure(
            camera, capture_time_s, T_base_camera, believed, lens, T_world_camera, poses, image, segmentation
        )

    def develop(self, shot: Exposure) -> tuple[np.ndarray, np.ndarray]:
        """The frame's image and segmentation: drawn by the render twin where it was not drawn at the shutter."""
        if shot.poses is not None:
            return through_lens(
                shot.lens, lambda pinhole: self._world.render_posed(shot.poses, pinhole, shot.T_world_camera)
            )
        return shot.image, shot.segmentation

    def _believed_intrinsics(self, camera: str, nominal: PinholeCamera) -> PinholeCamera:
        """What the robot's software holds for this camera: its calibration where one was loaded."""
        calibrated = self._calibration.get(camera) if self._calibration else None
        return nominal if calibrated is None else calibrated.scaled_to(nominal.width_px, nominal.height_px)
