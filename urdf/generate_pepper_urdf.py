"""Generate urdf/pepper.urdf: a Pepper description built from documented numbers.

Joint origins, axes, limits, speeds, efforts, camera poses and most masses are
the documented Aldebaran figures (NAOqi/ROS convention, metres, radians,
kilograms). The tree is rooted at the floor (`base_footprint`), so the pitch
and roll joints below the torso point the other way (-y / -x) compared with
the torso-rooted NAOqi files; joint values keep their NAOqi meaning.

Shapes are primitives sized to Pepper's silhouette; inertias are computed from
each link's mass and its main shape. Masses that the documentation does not
give (neck, wheels, fingers) are estimates chosen so that the total matches the
documented 28.7-29.6 kg.

The hand is a two-paddle gripper symmetric about the hand's x-z plane: the
`RHand`/`LHand` joint angle in radians *is* the NAOqi hand value (0 closed,
1 open); the second paddle mirrors it through a mimic joint.

Run `python urdf/generate_pepper_urdf.py` to rewrite the file; `--check`
exits non-zero when the file on disk differs from what this script makes.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

URDF_PATH = Path(__file__).with_name("pepper.urdf")

HALF_PI = math.pi / 2
FRAME_MASS_KG = 1e-3  # every link needs an inertial; pure frames get a token one
FRAME_INERTIA_KG_M2 = 1e-7


@dataclass(frozen=True)
class Box:
    size: tuple[float, float, float]


@dataclass(frozen=True)
class Cylinder:
    """Along the shape frame's z axis (URDF convention)."""

    radius: float
    length: float


@dataclass(frozen=True)
class Sphere:
    radius: float


Shape = Box | Cylinder | Sphere


@dataclass(frozen=True)
class Part:
    shape: Shape
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    material: str = "white"


@dataclass(frozen=True)
class Link:
    name: str
    mass_kg: float = FRAME_MASS_KG
    parts: tuple[Part, ...] = ()  # the first part carries the mass and sets the inertia


@dataclass(frozen=True)
class Joint:
    name: str
    kind: str  # revolute | fixed
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    lower_rad: float = 0.0
    upper_rad: float = 0.0
    velocity_rad_s: float = 0.0
    effort_nm: float = 0.0
    mimic_of: str | None = None
    mimic_multiplier: float = 1.0


MATERIALS = {
    "white": (0.93, 0.93, 0.92, 1.0),
    "grey": (0.55, 0.56, 0.58, 1.0),
    "dark": (0.16, 0.16, 0.18, 1.0),
    "lens": (0.05, 0.05, 0.12, 1.0),
}

# Cylinders are along z; these turn them along x or y.
ALONG_X = (0.0, HALF_PI, 0.0)
ALONG_Y = (HALF_PI, 0.0, 0.0)


@dataclass
class Description:
    links: list[Link] = field(default_factory=list)
    joints: list[Joint] = field(default_factory=list)

    def add(self, joint: Joint, link: Link) -> None:
        assert joint.child == link.name
        self.joints.append(joint)
        self.links.append(link)


def _frame(name: str) -> Link:
    return Link(name)


def _legs_and_torso(d: Description) -> None:
    d.links.append(_frame("base_footprint"))
    d.add(
        Joint("base_footprint_joint", "fixed", "base_footprint", "Tibia", xyz=(0, 0, 0.334)),
        Link(
            "Tibia",
            11.60,
            (
                Part(Cylinder(0.225, 0.27), xyz=(-0.02, 0, -0.16)),  # the skirt around the wheels
                Part(Cylinder(0.075, 0.10), xyz=(0, 0, -0.03), material="grey"),  # knee column
            ),
        ),
    )
    wheels = {
        "WheelFL": ((0.09, 0.155, -0.264), 1.07517),
        "WheelFR": ((0.09, -0.155, -0.264), -1.07517),
        "WheelB": ((-0.17, 0.0, -0.264), math.pi),
    }
    for name, (xyz, yaw) in wheels.items():
        d.add(
            Joint(f"{name}_joint", "fixed", "Tibia", f"{name}_link", xyz=xyz, rpy=(0, 0, yaw)),
            Link(f"{name}_link", 1.6, (Part(Sphere(0.07), material="dark"),)),
        )
    d.add(
        Joint(
            "KneePitch",
            "revolute",
            "Tibia",
            "Pelvis",
            axis=(0, -1, 0),
            lower_rad=-0.5149,
            upper_rad=0.5149,
            velocity_rad_s=2.93,
            effort_nm=27.7,
        ),
        Link("Pelvis", 2.459, (Part(Cylinder(0.075, 0.268), xyz=(0, 0, 0.134)),)),
    )
    d.add(
        Joint(
            "HipPitch",
            "revolute",
            "Pelvis",
            "Hip",
            xyz=(0, 0, 0.268),
            axis=(0, -1, 0),
            lower_rad=-1.0385,
            upper_rad=1.0385,
            velocity_rad_s=2.93,
            effort_nm=19.8,
        ),
        Link("Hip", 1.023, (Part(Cylinder(0.085, 0.079), xyz=(0, 0, 0.0395), material="grey"),)),
    )
    d.add(
        Joint(
            "HipRoll",
            "revolute",
            "Hip",
            "torso_pivot",
            xyz=(-2e-5, 0, 0.079),
            axis=(-1, 0, 0),
            lower_rad=-0.5149,
            upper_rad=0.5149,
            velocity_rad_s=2.27,
            effort_nm=10.2,
        ),
        _frame("torso_pivot"),
    )
    d.add(
        # The NAOqi torso frame sits 0.139 m above the HipRoll axis.
        Joint("torso_joint", "fixed", "torso_pivot", "torso", xyz=(0, 0, 0.139)),
        Link(
            "torso",
            3.995,
            (
                Part(Box((0.17, 0.25, 0.27)), xyz=(-0.02, 0, -0.025)),
                Part(Box((0.012, 0.20, 0.14)), xyz=(0.066, 0, -0.02), material="dark"),  # tablet
            ),
        ),
    )


def _head(d: Description) -> None:
    d.add(
        Joint(
            "HeadYaw",
            "revolute",
            "torso",
            "Neck",
            xyz=(-0.038, 0, 0.1699),
            lower_rad=-2.0857,
            upper_rad=2.0857,
            velocity_rad_s=7.34,
            effort_nm=2.0,
        ),
        Link("Neck", 0.28, (Part(Cylinder(0.035, 0.07), xyz=(0, 0, -0.035), material="grey"),)),
    )
    d.add(
        Joint(
            "HeadPitch",
            "revolute",
            "Neck",
            "Head",
            axis=(0, 1, 0),
            lower_rad=-0.7069,
            upper_rad=0.6370,
            velocity_rad_s=9.23,
            effort_nm=2.0,
        ),
        Link("Head", 1.519, (Part(Sphere(0.095), xyz=(0, 0, 0.11)),)),
    )
    cameras = {
        "CameraTop": ((0.08601, 0, 0.16284), (0.0, 0.0, 0.0)),
        "CameraBottom": ((0.09262, 0, 0.06177), (0.0, 0.698132, 0.0)),
    }
    for name, (xyz, rpy) in cameras.items():
        d.add(
            Joint(f"{name}_joint", "fixed", "Head", f"{name}_frame", xyz=xyz, rpy=rpy),
            Link(
                f"{name}_frame",
                parts=(Part(Cylinder(0.009, 0.004), rpy=ALONG_X, material="lens"),),
            ),
        )
        d.add(
            # Optical frame: z forward, x right, y down.
            Joint(
                f"{name}_optical_frame_joint",
                "fixed",
                f"{name}_frame",
                f"{name}_optical_frame",
                rpy=(-HALF_PI, 0.0, -HALF_PI),
            ),
            _frame(f"{name}_optical_frame"),
        )


def _arm(d: Description, side: str) -> None:
    """One arm; `side` is "R" or "L". The left arm mirrors y and the roll limits."""
    s = -1.0 if side == "R" else 1.0
    p = side.lower()

    def roll_limits(lower: float, upper: float) -> tuple[float, float]:
        # Right-arm numbers are given; the left arm mirrors them.
        return (lower, upper) if side == "R" else (-upper, -lower)

    shoulder_roll = roll_limits(-1.5621, -0.0087)
    elbow_roll = roll_limits(0.0087, 1.5621)
    d.add(
        Joint(
            f"{side}ShoulderPitch",
            "revolute",
            "torso",
            f"{side}Shoulder",
            xyz=(-0.057, s * 0.14974, 0.08682),
            axis=(0, 1, 0),
            lower_rad=-2.0857,
            upper_rad=2.0857,
            velocity_rad_s=7.34,
            effort_nm=5.428,
        ),
        Link(f"{side}Shoulder", 0.3125, (Part(Sphere(0.048), material="grey"),)),
    )
    d.add(
        Joint(
            f"{side}ShoulderRoll",
            "revolute",
            f"{side}Shoulder",
            f"{side}Bicep",
            lower_rad=shoulder_roll[0],
            upper_rad=shoulder_roll[1],
            velocity_rad_s=9.23,
            effort_nm=2.666,
        ),
        Link(f"{side}Bicep", 0.505, (Part(Cylinder(0.042, 0.17), xyz=(0.09, s * 0.008, 0), rpy=ALONG_X),)),
    )
    d.add(
        Joint(
            f"{side}ElbowYaw",
            "revolute",
            f"{side}Bicep",
            f"{side}Elbow",
            xyz=(0.1812, s * 0.015, 0.00013),
            rpy=(0, -0.157079, 0),
            axis=(1, 0, 0),
            lower_rad=-2.0857,
            upper_rad=2.0857,
            velocity_rad_s=7.34,
            effort_nm=5.428,
        ),
        Link(f"{side}Elbow", 0.275, (Part(Sphere(0.038), material="grey"),)),
    )
    d.add(
        Joint(
            f"{side}ElbowRoll",
            "revolute",
            f"{side}Elbow",
            f"{side}ForeArm",
            lower_rad=elbow_roll[0],
            upper_rad=elbow_roll[1],
            velocity_rad_s=9.23,
            effort_nm=2.666,
        ),
        Link(f"{side}ForeArm", 0.166, (Part(Cylinder(0.034, 0.14), xyz=(0.075, 0, 0), rpy=ALONG_X),)),
    )
    d.add(
        Joint(
            f"{side}WristYaw",
            "revolute",
            f"{side}ForeArm",
            f"{p}_wrist",
            xyz=(0.15, 0, 0),
            axis=(1, 0, 0),
            lower_rad=-1.8239,
            upper_rad=1.8239,
            velocity_rad_s=17.38,
            effort_nm=0.2014,
        ),
        Link(f"{p}_wrist", 0.276, (Part(Cylinder(0.03, 0.03), xyz=(0.01, 0, 0), rpy=ALONG_X, material="grey"),)),
    )
    d.add(
        Joint(f"{p}_hand_joint", "fixed", f"{p}_wrist", f"{p}_hand", xyz=(0.025, 0, 0)),
        Link(f"{p}_hand", 0.02, (Part(Box((0.012, 0.05, 0.045)), xyz=(0, 0, -0.018)),)),
    )
    # Two paddles hinged at the palm, opening about the hand's z axis. The joint
    # angle in radians is the NAOqi hand value: 0 closed ... 1 open.
    for finger, y_hinge, multiplier in (("finger", 0.014, 1.0), ("thumb", -0.014, -1.0)):
        is_driver = finger == "finger"
        lower, upper = (0.02, 0.98) if is_driver else (-0.98, -0.02)
        d.add(
            Joint(
                f"{side}Hand" if is_driver else f"{side}HandThumb",
                "revolute",
                f"{p}_hand",
                f"{p}_{finger}",
                xyz=(0.005, y_hinge, -0.018),
                axis=(0, 0, 1),
                lower_rad=lower,
                upper_rad=upper,
                velocity_rad_s=12.56,
                effort_nm=0.144,
                mimic_of=None if is_driver else f"{side}Hand",
                mimic_multiplier=multiplier,
            ),
            Link(f"{p}_{finger}", 0.02, (Part(Box((0.08, 0.008, 0.04)), xyz=(0.04, 0, 0), material="grey"),)),
        )
    d.add(
        # Where the centre of a grasped object sits: 0.07 m ahead of the wrist, 1.8 cm below its axis.
        Joint(f"{p}_grasp_joint", "fixed", f"{p}_wrist", f"{p}_grasp", xyz=(0.07, 0, -0.018)),
        _frame(f"{p}_grasp"),
    )


def pepper_description() -> Description:
    d = Description()
    _legs_and_torso(d)
    _head(d)
    _arm(d, "R")
    _arm(d, "L")
    return d


# ---------------------------------------------------------------- inertia ----


def _principal_inertia(shape: Shape, mass_kg: float) -> tuple[float, float, float]:
    if isinstance(shape, Box):
        x, y, z = shape.size
        return (mass_kg * (y * y + z * z) / 12, mass_kg * (x * x + z * z) / 12, mass_kg * (x * x + y * y) / 12)
    if isinstance(shape, Cylinder):
        r, h = shape.radius, shape.length
        side = mass_kg * (3 * r * r + h * h) / 12
        return (side, side, mass_kg * r * r / 2)
    r = shape.radius
    i = 2 * mass_kg * r * r / 5
    return (i, i, i)


# ------------------------------------------------------------------ output ---


def _num(value: float) -> str:
    """Shortest text that reads back as the same float (exact round trip, stable output)."""
    value = float(value)
    if value == 0.0:
        return "0"
    return repr(int(value)) if value.is_integer() else repr(value)


def _vec(values: tuple[float, ...]) -> str:
    return " ".join(_num(v) for v in values)


def _geometry(shape: Shape) -> str:
    if isinstance(shape, Box):
        return f'<box size="{_vec(shape.size)}"/>'
    if isinstance(shape, Cylinder):
        return f'<cylinder radius="{_num(shape.radius)}" length="{_num(shape.length)}"/>'
    return f'<sphere radius="{_num(shape.radius)}"/>'


def _origin(xyz: tuple[float, ...], rpy: tuple[float, ...]) -> str:
    return f'<origin xyz="{_vec(xyz)}" rpy="{_vec(rpy)}"/>'


def _link_xml(link: Link) -> list[str]:
    out = [f'  <link name="{link.name}">']
    if link.parts:
        main = link.parts[0]
        ixx, iyy, izz = _principal_inertia(main.shape, link.mass_kg)
        inertial_origin = _origin(main.xyz, main.rpy)
    else:
        ixx = iyy = izz = FRAME_INERTIA_KG_M2
        inertial_origin = _origin((0, 0, 0), (0, 0, 0))
    out += [
        "    <inertial>",
        f"      {inertial_origin}",
        f'      <mass value="{_num(link.mass_kg)}"/>',
        f'      <inertia ixx="{_num(ixx)}" ixy="0" ixz="0" iyy="{_num(iyy)}" iyz="0" izz="{_num(izz)}"/>',
        "    </inertial>",
    ]
    for part in link.parts:
        geometry = _geometry(part.shape)
        origin = _origin(part.xyz, part.rpy)
        out += [
            "    <visual>",
            f"      {origin}",
            f"      <geometry>{geometry}</geometry>",
            f'      <material name="{part.material}"/>',
            "    </visual>",
            "    <collision>",
            f"      {origin}",
            f"      <geometry>{geometry}</geometry>",
            "    </collision>",
        ]
    out.append("  </link>")
    return out


def _joint_xml(joint: Joint) -> list[str]:
    out = [
        f'  <joint name="{joint.name}" type="{joint.kind}">',
        f'    <parent link="{joint.parent}"/>',
        f'    <child link="{joint.child}"/>',
        f"    {_origin(joint.xyz, joint.rpy)}",
    ]
    if joint.kind != "fixed":
        out += [
            f'    <axis xyz="{_vec(joint.axis)}"/>',
            f'    <limit lower="{_num(joint.lower_rad)}" upper="{_num(joint.upper_rad)}" '
            f'effort="{_num(joint.effort_nm)}" velocity="{_num(joint.velocity_rad_s)}"/>',
        ]
    if joint.mimic_of:
        out.append(f'    <mimic joint="{joint.mimic_of}" multiplier="{_num(joint.mimic_multiplier)}" offset="0"/>')
    out.append("  </joint>")
    return out


def render_urdf(d: Description | None = None) -> str:
    d = d or pepper_description()
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by urdf/generate_pepper_urdf.py; edit that script, not this file. -->",
        '<robot name="pepper">',
    ]
    for name, rgba in MATERIALS.items():
        lines += [f'  <material name="{name}">', f'    <color rgba="{_vec(rgba)}"/>', "  </material>"]
    for link in d.links:
        lines += _link_xml(link)
    for joint in d.joints:
        lines += _joint_xml(joint)
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if pepper.urdf is out of date")
    args = parser.parse_args(argv)
    text = render_urdf()
    if args.check:
        if URDF_PATH.read_text() != text:
            print(f"{URDF_PATH} is out of date: run python {Path(__file__).name}", file=sys.stderr)
            return 1
        print(f"{URDF_PATH} is up to date")
        return 0
    URDF_PATH.write_text(text)
    total = sum(link.mass_kg for link in pepper_description().links)
    print(f"wrote {URDF_PATH} ({total:.2f} kg)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
