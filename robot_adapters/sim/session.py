"""Start a simulated Pepper in a scenario world: the adapter for the planner, ground truth for evaluation.

    with SimSession.from_scenario(load_scenario(), trial=3) as sim:
        sim.adapter.connect()
        ...                      # the planner only ever sees sim.adapter
        sim.truth.target_in_base()  # evaluation code only

The two share one lock, so that ground truth never reads the world halfway
through a control step.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np

from backend.config import RobotSettings, SimSettings
from backend.geometry.camera_file import cameras_of
from backend.geometry.transforms import apply, invert
from backend.kinematics.cameras import optical_frame
from backend.kinematics.urdf_model import load_urdf
from backend.paths import cache_dir
from backend.pepper import URDF_PATH
from robot_adapters.sim.adapter import SimRobotAdapter
from robot_adapters.sim.scenario import ScenarioSpec, WorldSpec, generate_world
from robot_adapters.sim.world import SimWorld

GRASP_HEIGHT_FRACTION = 0.4  # a grasp aims at the body, below the shoulder


class GroundTruth:
    """What the simulator knows and the robot does not. For evaluation and oracles, never the planner."""

    def __init__(self, world: SimWorld, lock: threading.RLock) -> None:
        self._world = world
        self._lock = lock
        self._model = load_urdf(URDF_PATH)

    @property
    def world_spec(self) -> WorldSpec:
        return self._world.spec

    @property
    def target_body(self) -> int:
        return self._world.target.body

    def printed_objects(self) -> dict[int, str]:
        """The body id of every object with text printed on it (the medicine cartons), and that text."""
        with self._lock:
            spec = self._world.spec
            bodies = [self._world.target, *self._world.distractors]
            printed = zip(bodies, [spec.target, *spec.distractors], strict=True)
            return {prop.body: placed.label_text for prop, placed in printed if placed.label_text}

    def object_centre_in_base(self, body: int) -> np.ndarray:
        """The centre of a table object (the target or another) half its height above its base, in the true base
        frame."""
        with self._lock:
            spec = self._world.spec
            objects = zip([self._world.target, *self._world.distractors], [spec.target, *spec.distractors], strict=True)
            for prop, placed in objects:
                if prop.body == body:
                    centre = self._world.prop_pose(prop) @ np.array([0.0, 0.0, placed.height_m / 2, 1.0])
                    return apply(invert(self._world.T_world_base()), centre[:3])
        raise KeyError(f"no table object has body id {body}")

    def robot_pose(self) -> tuple[float, float, float]:
        """True (x, y, yaw) of base_footprint in the world (odometry may differ)."""
        with self._lock:
            return self._world.true_pose

    def target_pose_world(self) -> np.ndarray:
        """Frame at the centre of the bottle's base, z along its axis."""
        with self._lock:
            return self._world.prop_pose(self._world.target)

    def target_point_world(self, height_fraction: float) -> np.ndarray:
        """The point on the bottle's axis at this fraction of its height (0 base, 1 top)."""
        T = self.target_pose_world()
        return apply(T, (0.0, 0.0, height_fraction * self._world.spec.target.height_m))

    def target_point_in_base(self, height_fraction: float) -> np.ndarray:
        """The same point in the robot's true base frame."""
        with self._lock:
            T_world_base = self._world.T_world_base()
        return apply(invert(T_world_base), self.target_point_world(height_fraction))

    def target_centre_world(self) -> np.ndarray:
        """The point a grasp aims at: on the bottle's axis, at 40 % of its height (the body)."""
        return self.target_point_world(GRASP_HEIGHT_FRACTION)

    def target_in_base(self) -> np.ndarray:
        return self.target_point_in_base(GRASP_HEIGHT_FRACTION)

    def camera_to_target_distance(self, camera: str) -> float:
        """Range from the camera's optical centre to the bottle's grasp point, in metres."""
        with self._lock:
            joints = self._world.joint_positions()
            T_world_camera = self._world.T_world_base() @ self._model.fk(optical_frame(camera), joints)
        return float(np.linalg.norm(self.target_centre_world() - T_world_camera[:3, 3]))

    def target_height_m(self) -> float:
        return float(self._world.spec.target.height_m)

    def support_height_m(self) -> float:
        """The table top the bottle stands on."""
        return float(self._world.spec.table.height_m)

    def target_height_above_table_m(self) -> float:
        return float(self.target_pose_world()[2, 3] - self._world.spec.table.height_m)

    def target_upright(self, tolerance_rad: float = math.radians(20)) -> bool:
        return float(self.target_pose_world()[2, 2]) >= math.cos(tolerance_rad)

    def held_by(self) -> str | None:
        """The hand holding the bottle: fixed to it, or pinched between both of its paddles."""
        with self._lock:
            for side, attachment in self._world.attachments.items():
                if attachment.body == self._world.target.body:
                    return side
            for side in ("right", "left"):
                if self._world.target.body in self._world.held_by_both_paddles(side):
                    return side
        return None

    def holds_another_object(self) -> bool:
        """Whether a hand holds something other than the bottle: the grasp took a look-alike."""
        with self._lock:
            others = {d.body for d in self._world.distractors}
            if any(attachment.body in others for attachment in self._world.attachments.values()):
                return True
            return any(others & self._world.held_by_both_paddles(side) for side in ("right", "left"))

    def last_segmentation(self) -> tuple[float, str, np.ndarray] | None:
        """(capture time, camera, body-id mask) of the last frame the adapter rendered."""
        with self._lock:
            return self._world.last_segmentation


class SimSession:
    def __init__(
        self,
        world_spec: WorldSpec,
        settings: SimSettings | None = None,
        asset_dir: Path | None = None,
        robot: RobotSettings | None = None,
        watchdog: bool = True,
    ):
        self.settings = settings or SimSettings()
        robot = robot or RobotSettings()
        self.lock = threading.RLock()
        self.world = SimWorld(world_spec, self.settings, asset_dir or cache_dir("sim-assets"))
        self.adapter = SimRobotAdapter(
            self.world,
            self.settings,
            seed=world_spec.seed * 1000 + world_spec.trial,
            lock=self.lock,
            watchdog_timeout_s=robot.watchdog_timeout_s if watchdog else None,
            calibration=cameras_of(robot.camera_file),
        )
        self.truth = GroundTruth(self.world, self.lock)

    @classmethod
    def from_scenario(cls, spec: ScenarioSpec, trial: int = 0, settings: SimSettings | None = None) -> SimSession:
        return cls(generate_world(spec, trial), settings)

    def close(self) -> None:
        self.adapter.close()
        with self.lock:
            self.world.close()

    def __enter__(self) -> SimSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
