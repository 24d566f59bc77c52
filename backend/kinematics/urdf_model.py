"""A URDF kinematic tree with forward kinematics in plain numpy.

This is the one reader of `urdf/pepper.urdf` that needs no placo or pybullet:
geometry, the CCD baseline and the tests use it. Joint values are a mapping
from joint name to radians (metres for prismatic joints); joints left out are
at 0, mimic joints follow their leader unless given explicitly.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.errors import UnknownFrameError, UnknownJointError
from backend.geometry.transforms import Matrix, axis_angle_to_matrix, invert, make_transform, transform_from_xyz_rpy

MOVABLE_KINDS = ("revolute", "prismatic", "continuous")


@dataclass(frozen=True)
class JointSpec:
    name: str
    kind: str
    parent: str
    child: str
    T_parent_joint: Matrix
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float
    effort: float
    mimic_of: str | None = None
    mimic_multiplier: float = 1.0
    mimic_offset: float = 0.0

    @property
    def movable(self) -> bool:
        return self.kind in MOVABLE_KINDS

    def motion(self, value: float) -> Matrix:
        """Transform from the joint frame to the child link at this joint value."""
        if self.kind in ("revolute", "continuous"):
            return make_transform(axis_angle_to_matrix(self.axis, value))
        if self.kind == "prismatic":
            return make_transform(translation=self.axis * value)
        return np.eye(4)


@dataclass(frozen=True)
class LinkSpec:
    name: str
    mass_kg: float


class RobotModel:
    """Kinematic tree of one URDF: frames, joints, limits and forward kinematics."""

    def __init__(self, name: str, links: list[LinkSpec], joints: list[JointSpec]) -> None:
        self.name = name
        self.links = {link.name: link for link in links}
        self.joints = {joint.name: joint for joint in joints}
        self._joint_to_child: dict[str, JointSpec] = {j.child: j for j in joints}
        roots = [name for name in self.links if name not in self._joint_to_child]
        if len(roots) != 1:
            raise ValueError(f"a URDF tree needs exactly one root link, found {roots}")
        self.root = roots[0]
        self._chains: dict[str, tuple[JointSpec, ...]] = {}

    @property
    def frames(self) -> tuple[str, ...]:
        return tuple(self.links)

    @property
    def movable_joints(self) -> tuple[str, ...]:
        return tuple(name for name, j in self.joints.items() if j.movable)

    @property
    def total_mass_kg(self) -> float:
        return sum(link.mass_kg for link in self.links.values())

    def joint(self, name: str) -> JointSpec:
        try:
            return self.joints[name]
        except KeyError:
            raise UnknownJointError(f"unknown joint {name!r}; known joints: {', '.join(self.movable_joints)}") from None

    def limits(self, name: str) -> tuple[float, float]:
        j = self.joint(name)
        return j.lower, j.upper

    def chain(self, frame: str) -> tuple[JointSpec, ...]:
        """Joints from the root down to `frame`, in order."""
        if frame not in self._chains:
            if frame not in self.links:
                raise UnknownFrameError(f"unknown frame {frame!r}; see RobotModel.frames for the names")
            joints: list[JointSpec] = []
            link = frame
            while link != self.root:
                joint = self._joint_to_child[link]
                joints.append(joint)
                link = joint.parent
            self._chains[frame] = tuple(reversed(joints))
        return self._chains[frame]

    def joint_value(self, joint: JointSpec, q: Mapping[str, float]) -> float:
        if joint.name in q:
            return float(q[joint.name])
        if joint.mimic_of is not None:
            return joint.mimic_multiplier * float(q.get(joint.mimic_of, 0.0)) + joint.mimic_offset
        return 0.0

    def fk(self, frame: str, q: Mapping[str, float] | None = None) -> Matrix:
        """Pose of `frame` in the root frame (`T_root_frame`)."""
        q = q or {}
        t = np.eye(4)
        for joint in self.chain(frame):
            t = t @ joint.T_parent_joint
            if joint.movable:
                t = t @ joint.motion(self.joint_value(joint, q))
        return t

    def T_a_b(self, frame_a: str, frame_b: str, q: Mapping[str, float] | None = None) -> Matrix:
        """Pose of frame b in frame a."""
        return invert(self.fk(frame_a, q)) @ self.fk(frame_b, q)

    def clamp(self, q: Mapping[str, float]) -> dict[str, float]:
        out = {}
        for name, value in q.items():
            lower, upper = self.limits(name)
            out[name] = min(max(float(value), lower), upper)
        return out

    def neutral(self) -> dict[str, float]:
        """0 for every movable joint, moved to the nearest limit where 0 is outside it."""
        return self.clamp({name: 0.0 for name in self.movable_joints})


def _floats(text: str | None, default: tuple[float, ...]) -> np.ndarray:
    return np.array([float(v) for v in text.split()]) if text else np.array(default, dtype=float)


def parse_urdf(text: str) -> RobotModel:
    root = ET.fromstring(text)
    links = []
    for el in root.findall("link"):
        mass_el = el.find("inertial/mass")
        links.append(LinkSpec(el.attrib["name"], float(mass_el.attrib["value"]) if mass_el is not None else 0.0))
    joints = []
    for el in root.findall("joint"):
        origin = el.find("origin")
        xyz = _floats(origin.attrib.get("xyz") if origin is not None else None, (0, 0, 0))
        rpy = _floats(origin.attrib.get("rpy") if origin is not None else None, (0, 0, 0))
        axis_el = el.find("axis")
        axis = _floats(axis_el.attrib.get("xyz") if axis_el is not None else None, (1, 0, 0))
        limit = el.find("limit")
        kind = el.attrib["type"]
        if kind == "continuous":
            lower, upper = -math.inf, math.inf
        elif limit is not None:
            lower, upper = float(limit.attrib.get("lower", 0)), float(limit.attrib.get("upper", 0))
        else:
            lower = upper = 0.0
        mimic = el.find("mimic")
        joints.append(
            JointSpec(
                name=el.attrib["name"],
                kind=kind,
                parent=el.find("parent").attrib["link"],
                child=el.find("child").attrib["link"],
                T_parent_joint=transform_from_xyz_rpy(xyz, rpy),
                axis=axis / np.linalg.norm(axis),
                lower=lower,
                upper=upper,
                velocity=float(limit.attrib.get("velocity", 0)) if limit is not None else 0.0,
                effort=float(limit.attrib.get("effort", 0)) if limit is not None else 0.0,
                mimic_of=mimic.attrib["joint"] if mimic is not None else None,
                mimic_multiplier=float(mimic.attrib.get("multiplier", 1)) if mimic is not None else 1.0,
                mimic_offset=float(mimic.attrib.get("offset", 0)) if mimic is not None else 0.0,
            )
        )
    return RobotModel(root.attrib.get("name", "robot"), links, joints)


def load_urdf(path: str | Path) -> RobotModel:
    return parse_urdf(Path(path).read_text())
