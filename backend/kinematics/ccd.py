"""Cyclic coordinate descent (CCD), the reference's IK method (thesis §4.9.1), in numpy.

Each sweep visits the free joints from the hand back to the root and gives each
the angle that best brings the grasp frame onto the target (eq. 4.10-4.11),
here extended with the orientation terms: for a rotation about one axis both
the position and the axis-alignment errors are of the form A + B cos θ + C sin θ,
so the best angle is exact: θ = atan2(C, B). Values are clamped to the limits.
Kept as a baseline for `pepper-grasp bench ik`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from backend.config import CcdSettings, IkSettings
from backend.geometry.transforms import axis_angle_to_matrix, make_transform
from backend.kinematics.ik_problem import (
    IkRequest,
    IkResult,
    orientation_axis_pairs,
    orientation_residual,
    preliminary_posture,
    resolve_joint_set,
    validate_orientation,
    validate_start,
    validate_target,
    within_tolerance,
)
from backend.kinematics.urdf_model import RobotModel
from backend.pepper import BASE_JOINTS, arm


def solve_ccd(
    model: RobotModel, request: IkRequest, ccd: CcdSettings | None = None, ik: IkSettings | None = None
) -> IkResult:
    """Solve `request` on `model` (which must contain the base joints if the request moves them)."""
    ccd = ccd or CcdSettings()
    ik = ik or IkSettings()
    t0 = time.perf_counter()
    target = validate_target(request.target_m)
    orientation = validate_orientation(request.orientation)
    frame = request.frame or arm(request.hand).grasp_frame
    chain = model.chain(frame)
    known = model.movable_joints
    free = resolve_joint_set(request.hand, request.joint_set, request.blocked_joints, known)
    limits = {name: model.limits(name) for name in known}
    q = model.neutral()
    q.update(validate_start(request.start, limits))
    for name in BASE_JOINTS:
        if name in q:
            q[name] = 0.0
    if request.use_preliminary_posture:
        q.update({n: v for n, v in preliminary_posture(request.hand).items() if n in free})
    pairs = orientation_axis_pairs(orientation)
    lever2 = ccd.orientation_lever_m**2

    free_set = set(free)
    # Chain positions of the free joints, visited from the hand towards the root.
    order = [i for i, joint in enumerate(chain) if joint.name in free_set][::-1]

    def chain_poses() -> list[np.ndarray]:
        """World pose of each joint frame (before its own motion), plus the end frame last."""
        poses = []
        t = np.eye(4)
        for joint in chain:
            t = t @ joint.T_parent_joint
            poses.append(t)
            if joint.movable:
                t = t @ joint.motion(model.joint_value(joint, q))
        poses.append(t)
        return poses

    def errors(end: np.ndarray) -> tuple[float, float]:
        return float(np.linalg.norm(end[:3, 3] - target)), orientation_residual(orientation, end[:3, :3])

    pos, ori = errors(chain_poses()[-1])
    best = (pos + ori * ccd.orientation_lever_m, pos, ori, dict(q))
    sweeps = stall = 0
    while sweeps < ccd.max_sweeps and not (pos <= ik.converged_position_m and ori <= ik.converged_orientation_rad):
        sweeps += 1
        poses = chain_poses()  # joints before the one being moved keep their poses this sweep
        end = poses[-1]
        for i in order:
            joint = chain[i]
            frame_pose = poses[i]
            k = frame_pose[:3, :3] @ joint.axis
            lower, upper = limits[joint.name]
            if joint.kind == "prismatic":
                wanted = float(k @ (target - end[:3, 3]))
            else:
                c = frame_pose[:3, 3]
                u, v = end[:3, 3] - c, target - c
                cos_term = v @ (u - k * (k @ u))
                sin_term = v @ np.cross(k, u)
                for local_axis, base_axis in pairs:
                    a = end[:3, :3] @ local_axis
                    cos_term += lever2 * (base_axis @ (a - k * (k @ a)))
                    sin_term += lever2 * (base_axis @ np.cross(k, a))
                wanted = math.atan2(sin_term, cos_term)
            new_value = min(max(q[joint.name] + wanted, lower), upper)
            delta = new_value - q[joint.name]
            q[joint.name] = new_value
            # Moving this joint moves the end frame rigidly about (or along) its world axis.
            if joint.kind == "prismatic":
                end = make_transform(translation=k * delta) @ end
            else:
                rotation = axis_angle_to_matrix(k, delta)
                end = make_transform(rotation, c - rotation @ c) @ end
        pos, ori = errors(end)
        score = pos + ori * ccd.orientation_lever_m
        if score < best[0] - ik.stall_improvement_m:
            best, stall = (score, pos, ori, dict(q)), 0
        else:
            stall += 1
            if stall >= ccd.stall_sweeps:
                break
    _, pos, ori, q_best = best
    return IkResult(
        reached=within_tolerance(ik, pos, ori),
        residual_m=pos,
        orientation_residual_rad=ori,
        iterations=sweeps,
        solve_time_s=time.perf_counter() - t0,
        joints=q_best,
        moved_joints=free,
    )
