"""The furniture and objects of a simulated room, as pybullet bodies.

Objects get one pre-sized, textured mesh file each (from `meshes`),
which both of pybullet's renderers show correctly. Object frames sit at the
centre of the object's base; each object's centre of mass is higher, which
pybullet reports instead, so `Prop.com_offset_m` is kept to convert.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.util.quiet_import import import_quietly
from robot_adapters.sim import meshes
from robot_adapters.sim.meshes.cartons import CartonPrint, write_carton
from robot_adapters.sim.scenario import Furniture, Placed, TableWorld

pybullet = import_quietly("pybullet")

WALL_HEIGHT_M = 2.5
WALL_THICKNESS_M = 0.1
TABLE_TOP_THICKNESS_M = 0.03
TABLE_LEG_SIZE_M = 0.05
TABLE_LEG_INSET_M = 0.06
OBJECT_FRICTION = 0.9
CARTON_STRENGTHS = ("100 mg", "200 mg", "250 mg", "400 mg", "500 mg", "20 mg", "5 mg")
CARTON_COUNTS = ("14 tablets", "20 tablets", "24 tablets", "28 tablets", "30 capsules", "16 caplets")


@dataclass(frozen=True)
class Prop:
    body: int
    kind: str
    com_offset_m: tuple[float, float, float]  # centre of mass in the object's frame


def _rgb255(rgb) -> tuple[int, int, int]:
    return tuple(int(round(255 * min(max(c, 0.0), 1.0))) for c in rgb)


def _mesh_body(
    client: int, obj_path: Path, mass_kg: float, position, yaw_rad: float, com_z_m: float, fixed: bool = False
) -> int:
    orientation = pybullet.getQuaternionFromEuler([0, 0, yaw_rad])
    return meshes.load_textured_body(
        client, obj_path, 0.0 if fixed else mass_kg, position, orientation, com_offset_m=(0.0, 0.0, com_z_m)
    )


def spawn_room(
    client: int, size_m: tuple[float, float], furniture: Sequence[Furniture], asset_dir: Path, seed: int
) -> tuple[int, list[int]]:
    """Floor, ceiling, four walls with a door, and the furniture along the walls: all static obstacles."""
    sx, sy = size_m
    floor_obj = meshes.write_box_obj(asset_dir, "floor", (sx, sy, 0.01), meshes.floor_texture(seed))
    floor = _mesh_body(client, floor_obj, 0.0, (0.0, 0.0, -0.01), 0.0, 0.005, fixed=True)
    walls = []
    wall_colour = _rgb255((0.86, 0.84, 0.78))
    for i, (x, y, length, yaw) in enumerate(
        [(sx / 2, 0, sy, math.pi / 2), (-sx / 2, 0, sy, math.pi / 2), (0, sy / 2, sx, 0.0), (0, -sy / 2, sx, 0.0)]
    ):
        obj = meshes.write_box_obj(
            asset_dir,
            f"wall{i}",
            (length, WALL_THICKNESS_M, WALL_HEIGHT_M),
            meshes.plain_texture(wall_colour, seed + i),
        )
        walls.append(_mesh_body(client, obj, 0.0, (x, y, 0.0), yaw, WALL_HEIGHT_M / 2, fixed=True))
    ceiling = meshes.write_box_obj(asset_dir, "ceiling", (sx, sy, 0.05), meshes.plain_texture((236, 236, 232), seed))
    walls.append(_mesh_body(client, ceiling, 0.0, (0.0, 0.0, WALL_HEIGHT_M), 0.0, 0.025, fixed=True))
    door = meshes.write_box_obj(
        asset_dir, "door", (0.9, 0.04, 2.0), meshes.plain_texture(_rgb255((0.45, 0.3, 0.2)), seed)
    )
    walls.append(_mesh_body(client, door, 0.0, (-sx / 2 + 0.05, 1.0, 0.0), math.pi / 2, 1.0, fixed=True))
    for i, piece in enumerate(furniture):
        size = (piece.width_m, piece.depth_m, piece.height_m)
        obj = meshes.write_box_obj(
            asset_dir, f"cabinet{i}", size, meshes.box_texture(_rgb255(piece.colour), seed + 10 + i)
        )
        walls.append(_mesh_body(client, obj, 0.0, (*piece.centre_m, 0.0), piece.yaw_rad, size[2] / 2, fixed=True))
    return floor, walls


def spawn_table(client: int, table: TableWorld, asset_dir: Path) -> list[int]:
    """A fixed table (top first, then four legs), the robot-facing edge along the table's +x side."""
    top_obj = meshes.write_box_obj(
        asset_dir,
        "table_top",
        (table.depth_m, table.width_m, TABLE_TOP_THICKNESS_M),
        meshes.wood_texture(int(1000 * table.height_m), _rgb255(table.colour)),
    )
    leg_h = table.height_m - TABLE_TOP_THICKNESS_M
    leg_obj = meshes.write_box_obj(
        asset_dir,
        "table_leg",
        (TABLE_LEG_SIZE_M, TABLE_LEG_SIZE_M, leg_h),
        meshes.plain_texture(_rgb255(np.array(table.colour) * 0.7), seed=1),
    )
    c = client
    orientation = pybullet.getQuaternionFromEuler([0, 0, table.yaw_rad])
    top = _mesh_body(c, top_obj, 0.0, (*table.centre_m, leg_h), table.yaw_rad, TABLE_TOP_THICKNESS_M / 2, fixed=True)
    dx = table.depth_m / 2 - TABLE_LEG_INSET_M
    dy = table.width_m / 2 - TABLE_LEG_INSET_M
    rotation = np.array(pybullet.getMatrixFromQuaternion(orientation)).reshape(3, 3)
    bodies = [top]
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        offset = rotation @ np.array([sx * dx, sy * dy, 0.0])
        bodies.append(
            _mesh_body(
                c,
                leg_obj,
                0.0,
                (table.centre_m[0] + offset[0], table.centre_m[1] + offset[1], 0.0),
                table.yaw_rad,
                leg_h / 2,
                fixed=True,
            )
        )
    return bodies


def spawn_target(client: int, target: Placed, asset_dir: Path) -> Prop:
    """The object a session fetches: a bottle, an empty drink can, a paper cup or a medicine carton."""
    if target.kind == "bottle":
        obj, com_z = meshes.write_bottle(
            asset_dir,
            target.shape,
            target.height_m,
            target.width_m,
            _rgb255(target.colour),
            _rgb255(target.label_colour),
            _rgb255(target.cap_colour),
            target.texture_seed,
        )
    elif target.kind == "can":
        obj, com_z = meshes.write_can(
            asset_dir, target.height_m, target.width_m, _rgb255(target.label_colour), target.texture_seed
        )
    elif target.kind == "cup":
        obj, com_z = meshes.write_distractor(
            asset_dir, "cup", target.height_m, target.width_m, _rgb255(target.colour), target.texture_seed
        )
    elif target.kind == "carton":
        size = (target.depth_m, target.width_m, target.height_m)
        obj, com_z = write_carton(asset_dir, carton_print(target), size, target.standing)
    else:
        raise ValueError(f"no target of kind {target.kind!r}: use bottle, can, cup or carton")
    body = _mesh_body(client, obj, target.mass_kg, target.position_m, target.yaw_rad, com_z)
    friction = OBJECT_FRICTION if target.friction is None else target.friction
    pybullet.changeDynamics(
        body, -1, lateralFriction=friction, rollingFriction=0.001, spinningFriction=0.001, physicsClientId=client
    )
    return Prop(body, target.kind, (0.0, 0.0, com_z))


def carton_print(item: Placed) -> CartonPrint:
    """What a carton of the scenario has printed on it: its name, and a strength and count drawn from its seed."""
    rng = np.random.default_rng(item.texture_seed)
    return CartonPrint(
        name=item.label_text,
        strength=CARTON_STRENGTHS[int(rng.integers(len(CARTON_STRENGTHS)))],
        count=CARTON_COUNTS[int(rng.integers(len(CARTON_COUNTS)))],
        font=item.font,
        board_rgb=_rgb255(item.colour),
        ink_rgb=_rgb255(item.ink_colour),
        band_rgb=_rgb255(item.label_colour),
    )


def spawn_distractor(client: int, item: Placed, asset_dir: Path) -> Prop:
    if item.kind == "carton":
        size = (item.depth_m, item.width_m, item.height_m)
        obj, com_z = write_carton(asset_dir, carton_print(item), size, item.standing)
    else:
        obj, com_z = meshes.write_distractor(
            asset_dir, item.kind, item.height_m, item.width_m, _rgb255(item.colour), item.texture_seed
        )
    body = _mesh_body(client, obj, item.mass_kg, item.position_m, item.yaw_rad, com_z)
    pybullet.changeDynamics(body, -1, lateralFriction=OBJECT_FRICTION, physicsClientId=client)
    return Prop(body, item.kind, (0.0, 0.0, com_z))
