"""pybullet's `calculateInverseKinematics` on the Pepper URDF, as an IK baseline.

pybullet cannot lock joints or align a single axis: joints outside the
requested set get a very large damping, and the side grasp is given as the
full orientation that points the hand away from its shoulder.
"""

from __future__ import annotations

import math
import time

import numpy as np

from backend.config import IkSettings
from backend.geometry.transforms import matrix_to_quaternion_xyzw, rot_z
from backend.kinematics.ik_problem import (
    AxisAlignment,
    FullOrientation,
    IkRequest,
    IkResult,
    orientation_residual,
    preliminary_posture,
    resolve_joint_set,
    validate_orientation,
    validate_start,
    validate_target,
    within_tolerance,
)
from backend.kinematics.urdf_model import RobotModel
from backend.pepper import URDF_PATH, arm
from backend.util.quiet_import import import_quietly

pybullet = import_quietly("pybullet")

LOCKED_JOINT_DAMPING = 1e4
FREE_JOINT_DAMPING = 0.01
MAX_ITERATIONS = 200
RESIDUAL_THRESHOLD_M = 1e-5


class PybulletIk:
    def __init__(self, model: RobotModel, settings: IkSettings | None = None) -> None:
        self.model = model
        self.settings = settings or IkSettings()
        self._client = pybullet.connect(pybullet.DIRECT)
        self._body = pybullet.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=self._client)
        self._dofs: list[tuple[int, str]] = []
        self._link_index: dict[str, int] = {}
        for index in range(pybullet.getNumJoints(self._body, physicsClientId=self._client)):
            info = pybullet.getJointInfo(self._body, index, physicsClientId=self._client)
            self._link_index[info[12].decode()] = index
            if info[2] != pybullet.JOINT_FIXED:
                self._dofs.append((index, info[1].decode()))

    def close(self) -> None:
        if pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)

    def __enter__(self) -> PybulletIk:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _target_quaternion(self, request: IkRequest, target: np.ndarray, q: dict[str, float]) -> tuple | None:
        orientation = request.orientation
        if orientation is None:
            return None
        if isinstance(orientation, FullOrientation):
            return matrix_to_quaternion_xyzw(orientation.R_base_grasp)
        assert isinstance(orientation, AxisAlignment)
        shoulder = self.model.fk(arm(request.hand).shoulder_frame, q)[:3, 3]
        yaw = math.atan2(target[1] - shoulder[1], target[0] - shoulder[0])
        return matrix_to_quaternion_xyzw(rot_z(yaw))

    def solve(self, request: IkRequest) -> IkResult:
        t0 = time.perf_counter()
        target = validate_target(request.target_m)
        orientation = validate_orientation(request.orientation)
        names = [name for _, name in self._dofs]
        free = set(resolve_joint_set(request.hand, request.joint_set, request.blocked_joints, names))
        limits = {name: self.model.limits(name) for name in names}
        q = {name: self.model.neutral()[name] for name in names}
        q.update(validate_start(request.start, limits))
        if request.use_preliminary_posture:
            q.update({n: v for n, v in preliminary_posture(request.hand).items() if n in free})
        for index, name in self._dofs:
            pybullet.resetJointState(self._body, index, q[name], physicsClientId=self._client)
        frame = request.frame or arm(request.hand).grasp_frame
        quaternion = self._target_quaternion(request, target, q)
        lower = [limits[n][0] for n in names]
        upper = [limits[n][1] for n in names]
        kwargs = dict(
            lowerLimits=lower,
            upperLimits=upper,
            jointRanges=[u - lo for lo, u in zip(lower, upper, strict=True)],
            restPoses=[q[n] for n in names],
            jointDamping=[FREE_JOINT_DAMPING if n in free else LOCKED_JOINT_DAMPING for n in names],
            maxNumIterations=MAX_ITERATIONS,
            residualThreshold=RESIDUAL_THRESHOLD_M,
            physicsClientId=self._client,
        )
        if quaternion is not None:
            kwargs["targetOrientation"] = quaternion
        values = pybullet.calculateInverseKinematics(self._body, self._link_index[frame], target.tolist(), **kwargs)
        elapsed = time.perf_counter() - t0
        # What a robot would execute: the joints of the set, clamped to their limits.
        solution = dict(q)
        for name, value in zip(names, values, strict=True):
            if name in free:
                solution[name] = min(max(float(value), limits[name][0]), limits[name][1])
        end = self.model.fk(frame, solution)
        pos = float(np.linalg.norm(end[:3, 3] - target))
        ori = orientation_residual(orientation, end[:3, :3])
        return IkResult(
            reached=within_tolerance(self.settings, pos, ori),
            residual_m=pos,
            orientation_residual_rad=ori,
            iterations=None,  # pybullet does not report how many it used
            solve_time_s=elapsed,
            joints=solution,
            moved_joints=tuple(n for n in names if n in free),
        )
