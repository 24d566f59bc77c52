"""Forward kinematics agrees with the documented Pepper and across placo, pybullet and numpy."""

from __future__ import annotations

import numpy as np
import pytest

from backend.geometry.transforms import apply, invert, rot_y
from backend.pepper import URDF_PATH
from backend.util.quiet_import import import_quietly

MM = 1e-3

# Facts sheet §1-2, at the zero posture.
DOCUMENTED_IN_TORSO = {
    "CameraTop_optical_frame": (0.0488, 0.0, 0.333),
    "CameraBottom_optical_frame": (0.0556, 0.0, 0.2315),
    "RShoulder": (-0.057, -0.14974, 0.08682),
    "LShoulder": (-0.057, 0.14974, 0.08682),
}


def _in_torso(model, frame, q=None):
    return (invert(model.fk("torso", q)) @ model.fk(frame, q))[:3, 3]


def test_torso_sits_at_0_820_m_and_the_shoulders_at_0_907_m(model):
    assert model.fk("torso")[:3, 3] == pytest.approx((0.0, 0.0, 0.820), abs=1 * MM)
    assert model.fk("RShoulder")[2, 3] == pytest.approx(0.907, abs=1 * MM)


@pytest.mark.parametrize("frame", sorted(DOCUMENTED_IN_TORSO))
def test_cameras_and_shoulders_are_where_the_documentation_puts_them(model, frame):
    assert _in_torso(model, frame) == pytest.approx(DOCUMENTED_IN_TORSO[frame], abs=1 * MM)


@pytest.mark.parametrize("side, sign", [("r", -1), ("l", 1)])
def test_the_grasp_point_is_7_cm_ahead_of_the_wrist(model, side, sign):
    # Documented chain: shoulder offset, elbow offset (pitched -9 deg), forearm 0.15 m, grasp (0.07, 0, -0.018).
    shoulder = np.array([-0.057, sign * 0.14974, 0.08682])
    elbow = shoulder + np.array([0.1812, sign * 0.015, 0.00013])
    grasp = elbow + rot_y(-0.157079) @ np.array([0.15 + 0.07, 0.0, -0.018])
    assert _in_torso(model, f"{side}_grasp") == pytest.approx(grasp, abs=1 * MM)


def test_optical_frames_look_forward_with_x_right_and_y_down(model):
    top = model.fk("CameraTop_optical_frame")[:3, :3]
    assert top[:, 2] == pytest.approx((1, 0, 0), abs=1e-9)  # z: forward
    assert top[:, 0] == pytest.approx((0, -1, 0), abs=1e-9)  # x: robot's right
    assert top[:, 1] == pytest.approx((0, 0, -1), abs=1e-9)  # y: down
    bottom_forward = model.fk("CameraBottom_optical_frame")[:3, 2]
    assert np.degrees(np.arctan2(-bottom_forward[2], bottom_forward[0])) == pytest.approx(40.0, abs=1e-4)


def _random_configurations(model, count, seed):
    rng = np.random.default_rng(seed)
    names = [n for n in model.movable_joints if model.joint(n).mimic_of is None]
    return [{n: float(rng.uniform(*model.limits(n))) for n in names} for _ in range(count)]


FRAMES = ("r_grasp", "l_grasp", "CameraTop_optical_frame", "CameraBottom_optical_frame", "torso", "r_finger")


def test_placo_and_numpy_agree_on_every_frame(model, kinematics):
    for q in _random_configurations(model, 20, seed=1):
        for frame in FRAMES:
            assert kinematics.fk(frame, q) == pytest.approx(model.fk(frame, q), abs=1e-9)


def test_pybullet_and_numpy_agree_on_every_frame(model):
    pybullet = import_quietly("pybullet")
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
        joints = {}
        for i in range(pybullet.getNumJoints(body, physicsClientId=client)):
            info = pybullet.getJointInfo(body, i, physicsClientId=client)
            joints[info[12].decode()] = (i, info[1].decode())
        for q in _random_configurations(model, 10, seed=2):
            for index, name in joints.values():
                value = model.joint_value(model.joint(name), q) if model.joint(name).movable else 0.0
                pybullet.resetJointState(body, index, value, physicsClientId=client)
            for frame in FRAMES:
                state = pybullet.getLinkState(
                    body, joints[frame][0], computeForwardKinematics=True, physicsClientId=client
                )
                assert np.array(state[4]) == pytest.approx(model.fk(frame, q)[:3, 3], abs=1e-6)
    finally:
        pybullet.disconnect(client)


def test_head_yaw_turns_the_cameras_about_the_neck(model):
    neck = model.fk("Neck")[:3, 3]
    at_zero = model.fk("CameraTop_optical_frame")[:3, 3]
    turned = model.fk("CameraTop_optical_frame", {"HeadYaw": np.pi / 2})[:3, 3]
    # A quarter turn to the left moves the camera from ahead of the neck to its left.
    assert apply(np.eye(4), turned - neck) == pytest.approx((0, at_zero[0] - neck[0], at_zero[2] - neck[2]), abs=1e-9)
