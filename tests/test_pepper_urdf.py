"""urdf/pepper.urdf: generated, complete, faithful to the documented numbers, loadable everywhere."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from backend.pepper import URDF_PATH
from backend.util.quiet_import import import_quietly
from tests.conftest import free_loopback_port

# Documented joint table (facts sheet §1): limits (rad) and max speed (rad/s).
DOCUMENTED_JOINTS = {
    "HeadYaw": (-2.0857, 2.0857, 7.34),
    "HeadPitch": (-0.7069, 0.6370, 9.23),
    "RShoulderPitch": (-2.0857, 2.0857, 7.34),
    "RShoulderRoll": (-1.5621, -0.0087, 9.23),
    "RElbowYaw": (-2.0857, 2.0857, 7.34),
    "RElbowRoll": (0.0087, 1.5621, 9.23),
    "RWristYaw": (-1.8239, 1.8239, 17.38),
    "RHand": (0.02, 0.98, 12.56),
    "LShoulderRoll": (0.0087, 1.5621, 9.23),
    "LElbowRoll": (-1.5621, -0.0087, 9.23),
    "HipRoll": (-0.5149, 0.5149, 2.27),
    "HipPitch": (-1.0385, 1.0385, 2.93),
    "KneePitch": (-0.5149, 0.5149, 2.93),
}


def test_the_file_is_exactly_what_the_generator_writes(urdf_generator):
    assert URDF_PATH.read_text() == urdf_generator.render_urdf()
    assert urdf_generator.main(["--check"]) == 0


def test_every_link_has_an_inertial_and_only_primitive_shapes():
    root = ET.parse(URDF_PATH).getroot()
    for link in root.findall("link"):
        assert link.find("inertial/mass") is not None, link.attrib["name"]
        inertia = link.find("inertial/inertia").attrib
        assert all(float(inertia[k]) > 0 for k in ("ixx", "iyy", "izz")), link.attrib["name"]
    assert root.find(".//mesh") is None


def test_total_mass_is_a_real_peppers(model):
    assert 28.0 <= model.total_mass_kg <= 30.0


def test_tree_is_rooted_at_the_floor_with_the_named_frames(model):
    assert model.root == "base_footprint"
    for frame in ("torso", "Head", "CameraTop_optical_frame", "CameraBottom_optical_frame", "r_grasp", "l_grasp"):
        assert frame in model.frames
    for joint in ("KneePitch", "HipPitch", "HipRoll", "RHand", "LHand"):
        assert model.joint(joint).movable


@pytest.mark.parametrize("name", sorted(DOCUMENTED_JOINTS))
def test_joint_limits_and_speeds_match_the_documentation(model, name):
    lower, upper, speed = DOCUMENTED_JOINTS[name]
    joint = model.joint(name)
    assert (joint.lower, joint.upper, joint.velocity) == pytest.approx((lower, upper, speed))


def test_each_hand_is_two_paddles_driven_by_one_value(model):
    for side in ("R", "L"):
        thumb = model.joint(f"{side}HandThumb")
        assert thumb.mimic_of == f"{side}Hand" and thumb.mimic_multiplier == -1.0
        closed = model.fk(f"{side.lower()}_finger", {f"{side}Hand": 0.02})
        opened = model.fk(f"{side.lower()}_finger", {f"{side}Hand": 0.98})
        # Opening swings the paddle away from the grasp axis.
        tip = np.array([0.08, 0, 0, 1])
        grasp = model.fk(f"{side.lower()}_grasp")[:3, 3]
        assert np.linalg.norm((opened @ tip)[:3] - grasp) > np.linalg.norm((closed @ tip)[:3] - grasp) + 0.03


def test_loads_in_placo():
    import placo

    robot = placo.RobotWrapper(str(URDF_PATH), placo.Flags.ignore_collisions)
    assert "RShoulderPitch" in list(robot.joint_names())
    assert robot.total_mass() == pytest.approx(28.873, abs=0.01)


def test_loads_in_pybullet_with_the_same_mass():
    pybullet = import_quietly("pybullet")
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
        n = pybullet.getNumJoints(body, physicsClientId=client)
        mass = sum(pybullet.getDynamicsInfo(body, i, physicsClientId=client)[0] for i in range(-1, n))
        names = {pybullet.getJointInfo(body, i, physicsClientId=client)[1].decode() for i in range(n)}
    finally:
        pybullet.disconnect(client)
    assert mass == pytest.approx(28.873, abs=0.01)
    assert {"KneePitch", "RHand", "CameraTop_optical_frame_joint"} <= names


def test_loads_in_vivers_urdf_viewer():
    import viser
    from viser.extras import ViserUrdf

    server = viser.ViserServer(host="127.0.0.1", port=free_loopback_port(), verbose=False)
    try:
        robot = ViserUrdf(server, URDF_PATH)
        lower, upper = (np.array(v) for v in zip(*robot.get_actuated_joint_limits().values(), strict=True))
        robot.update_cfg((lower + upper) / 2)
        assert "RShoulderPitch" in robot.get_actuated_joint_names()
    finally:
        server.stop()
