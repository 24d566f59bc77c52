"""Contact sheet of every generated object, rendered by pybullet at the robot camera's resolution.

Run `python -m robot_adapters.sim.meshes.preview [--egl] [output.png]`; it prints where the sheet went.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backend.util.images import blank, draw_text, write_png
from robot_adapters.sim.meshes.obj_files import load_textured_body, write_box_obj
from robot_adapters.sim.meshes.objects import BOOK_DEPTH_PER_WIDTH, write_bottle, write_distractor
from robot_adapters.sim.meshes.profiles import BOTTLE_DEFAULT_SIZES_M
from robot_adapters.sim.meshes.textures import plain_texture, wood_texture

_PREVIEW_PATH = Path("/tmp/object_meshes_preview.png")
_PREVIEW_CAMERA_PX = (320, 240)  # Pepper's top camera at the resolution the detector gets
_PREVIEW_CAMERA_VFOV_DEG = 43.7
_PREVIEW_GROUP_VFOV_DEG = 60.0  # wider, so a whole row of objects fits in one 320x240 frame
_PREVIEW_TABLE_HEIGHT_M = 0.72
_PREVIEW_CAMERA_RISE_M = 0.22  # above the table top: looking slightly down, as the robot's head does
_PREVIEW_TILE_DISTANCE_M = 0.55
_PREVIEW_TILE_SPACING_M = 0.6  # between objects on the tiles' table, so each tile shows one object
_PREVIEW_ROW_GAP_M = 0.04  # between neighbours in the group rows
_PREVIEW_GROUP_OFFSET_Y_M = 20.0  # the plain-background rows are built far from the tiles' table
_PREVIEW_GROUP_ROW_SPACING_M = 3.0  # between the centres of the bottle row and the distractor row
_PREVIEW_LIGHT = {
    "lightDirection": [-0.5, -0.9, 1.2],
    "lightAmbientCoeff": 0.6,
    "lightDiffuseCoeff": 0.5,
    "lightSpecularCoeff": 0.2,
    "shadow": 1,
}
_PREVIEW_BOTTLES = (
    ("water", (188, 212, 226), (24, 92, 196), (28, 70, 190)),
    ("soda", (52, 122, 64), (206, 28, 34), (214, 30, 30)),
    ("flask", (138, 78, 32), (238, 226, 196), (30, 30, 30)),
    ("slim", (236, 236, 232), (240, 160, 30), (240, 240, 240)),
)
_PREVIEW_DISTRACTORS = (
    ("cup", 0.09, 0.08, (240, 238, 230)),
    ("mug", 0.10, 0.085, (40, 90, 160)),
    ("vase", 0.22, 0.12, (170, 60, 50)),
    ("box", 0.12, 0.15, (186, 146, 98)),
    ("book", 0.035, 0.22, (30, 70, 120)),
)
_UPRIGHT = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class _PreviewObject:
    label: str
    obj_path: Path
    footprint_x_m: float  # width along the row, for spacing
    orientation_xyzw: tuple[float, float, float, float] = _UPRIGHT
    lift_m: float = 0.0  # origin above the table top


def _preview_objects(assets: Path) -> tuple[list[_PreviewObject], list[_PreviewObject]]:
    bottles = []
    for i, (shape, body, label, cap) in enumerate(_PREVIEW_BOTTLES):
        height, diameter = BOTTLE_DEFAULT_SIZES_M[shape]
        path, _ = write_bottle(assets, shape, height, diameter, body, label, cap, seed=i)
        bottles.append(_PreviewObject(f"bottle {shape}", path, diameter))
    distractors = []
    for kind, height, width, rgb in _PREVIEW_DISTRACTORS:
        path, _ = write_distractor(assets, kind, height, width, rgb, seed=7)
        footprint = {"mug": 1.3 * width, "box": width, "book": BOOK_DEPTH_PER_WIDTH * width}.get(kind, width)
        distractors.append(_PreviewObject(kind, path, footprint))
    # The same book stood upright (turned about x, cover towards the camera): its middle is its origin.
    book_length = _PREVIEW_DISTRACTORS[-1][2]
    upright = (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))
    distractors.append(
        _PreviewObject(
            "book standing", distractors[-1].obj_path, distractors[-1].footprint_x_m, upright, book_length / 2
        )
    )
    return bottles, distractors


def _preview(output: Path, use_egl: bool) -> None:
    import importlib.util

    from backend.util.quiet_import import import_quietly

    pybullet = import_quietly("pybullet")
    client = pybullet.connect(pybullet.DIRECT)
    if use_egl:
        spec = importlib.util.find_spec("eglRenderer")
        if spec is None or pybullet.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=client) < 0:
            raise SystemExit("the EGL renderer plugin did not load")
    renderer = pybullet.ER_BULLET_HARDWARE_OPENGL if use_egl else pybullet.ER_TINY_RENDERER
    width, height = _PREVIEW_CAMERA_PX
    table_z = _PREVIEW_TABLE_HEIGHT_M

    def place(item: _PreviewObject, x: float, y: float) -> int:
        return load_textured_body(client, item.obj_path, 0.0, (x, y, table_z + item.lift_m), item.orientation_xyzw)

    def shoot(eye: Sequence[float], target: Sequence[float], vfov_deg: float, label: str) -> np.ndarray:
        view = pybullet.computeViewMatrix(eye, target, (0, 0, 1))
        projection = pybullet.computeProjectionMatrixFOV(vfov_deg, width / height, 0.02, 10.0)
        rgba = pybullet.getCameraImage(width, height, view, projection, renderer=renderer, **_PREVIEW_LIGHT)[2]
        image = np.ascontiguousarray(np.asarray(rgba, np.uint8).reshape(height, width, 4)[:, :, :3])
        draw_text(image, (6, 4), label, (0, 0, 0))
        return image

    def furniture(x0: float, x1: float, y: float, top: np.ndarray, wall: np.ndarray) -> None:
        table_obj = write_box_obj(assets, "table", (x1 - x0, 2.0, 0.03), top)  # deep enough to fill the view
        load_textured_body(client, table_obj, 0.0, ((x0 + x1) / 2, y + 0.1, table_z - 0.03))
        wall_obj = write_box_obj(assets, "wall", (x1 - x0, 0.1, 2.5), wall)
        load_textured_body(client, wall_obj, 0.0, ((x0 + x1) / 2, y + 1.2, 0.0))

    with tempfile.TemporaryDirectory() as tmp:
        assets = Path(tmp)
        bottles, distractors = _preview_objects(assets)
        items = bottles + distractors

        # Rows on a plain background: what the brief for the detector looks like at a glance.
        y = _PREVIEW_GROUP_OFFSET_Y_M
        furniture(-4.0, 8.0, y, plain_texture((196, 194, 188), 2), plain_texture((226, 224, 218), 3))
        rows: list[np.ndarray] = []
        for centre_x, row, distance in ((0.0, bottles, 0.55), (_PREVIEW_GROUP_ROW_SPACING_M, distractors[:-1], 0.7)):
            span = sum(item.footprint_x_m for item in row) + _PREVIEW_ROW_GAP_M * (len(row) - 1)
            x = centre_x - span / 2
            for item in row:
                place(item, x + item.footprint_x_m / 2, y)
                x += item.footprint_x_m + _PREVIEW_ROW_GAP_M
            eye = (centre_x, y - distance, table_z + _PREVIEW_CAMERA_RISE_M)
            label = f"{'bottles' if row is bottles else 'distractors'}, {distance} m"
            rows.append(shoot(eye, (centre_x, y, table_z + 0.08), _PREVIEW_GROUP_VFOV_DEG, label))

        # One object per frame, on a wooden table, through the robot camera's own field of view.
        tiles_end = _PREVIEW_TILE_SPACING_M * len(items)
        furniture(-2.0, tiles_end + 2.0, 0.0, wood_texture(3), plain_texture((222, 218, 208), 1))
        tiles: list[np.ndarray] = []
        for i, item in enumerate(items):
            x = i * _PREVIEW_TILE_SPACING_M
            body = place(item, x, 0.0)
            lower, upper = pybullet.getAABB(body, physicsClientId=client)
            eye = (x, -_PREVIEW_TILE_DISTANCE_M, table_z + _PREVIEW_CAMERA_RISE_M)
            tiles.append(shoot(eye, (x, 0.0, (lower[2] + upper[2]) / 2), _PREVIEW_CAMERA_VFOV_DEG, item.label))
    pybullet.disconnect(client)

    columns = 4
    zoomed = [row.repeat(2, axis=0).repeat(2, axis=1) for row in rows]  # pixels as the detector gets them
    sheet = blank(columns * width, 2 * height + -(-len(tiles) // columns) * height)
    for i, row in enumerate(zoomed):
        sheet[: 2 * height, i * 2 * width : (i + 1) * 2 * width] = row
    for i, tile in enumerate(tiles):
        x, y = (i % columns) * width, 2 * height + (i // columns) * height
        sheet[y : y + height, x : x + width] = tile
    write_png(output, sheet)


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="Render every generated object at the robot camera's resolution.")
    parser.add_argument("output", nargs="?", type=Path, default=_PREVIEW_PATH)
    parser.add_argument("--egl", action="store_true", help="use pybullet's EGL renderer instead of TinyRenderer")
    arguments = parser.parse_args()
    _preview(arguments.output, arguments.egl)
    print(arguments.output)
