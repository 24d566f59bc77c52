"""Pepper's omnidirectional base as three virtual joints for whole-body IK.

placo's wheel task assumes no side slip, which does not fit omni wheels; a
prismatic x, a prismatic y and a revolute yaw between a floor frame (`odom`)
and `base_footprint` model the holonomic base exactly.
"""

from __future__ import annotations

from backend.pepper import BASE_FRAME, BASE_JOINTS

ODOM_FRAME = "odom"
_TOKEN_INERTIAL = (
    '<inertial><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>'
)


def with_planar_base(urdf_text: str, translation_limit_m: float, yaw_limit_rad: float) -> str:
    """The same robot, rooted at `odom`, with base_x, base_y, base_yaw above base_footprint."""
    x, y, yaw = BASE_JOINTS
    links = [ODOM_FRAME, f"{x}_link", f"{y}_link"]
    chain = [
        (x, "prismatic", links[0], links[1], "1 0 0", translation_limit_m, 0.55),
        (y, "prismatic", links[1], links[2], "0 1 0", translation_limit_m, 0.55),
        (yaw, "revolute", links[2], BASE_FRAME, "0 0 1", yaw_limit_rad, 2.0),
    ]
    extra = [f'  <link name="{name}">{_TOKEN_INERTIAL}</link>' for name in links]
    for name, kind, parent, child, axis, limit, velocity in chain:
        extra.append(
            f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<axis xyz="{axis}"/><limit lower="{-limit}" upper="{limit}" effort="100" velocity="{velocity}"/></joint>'
        )
    head, sep, tail = urdf_text.partition('<robot name="pepper">')
    if not sep:
        raise ValueError('not the Pepper URDF: no <robot name="pepper"> element')
    return head + sep + "\n" + "\n".join(extra) + tail
