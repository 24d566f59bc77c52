"""Medicine cartons: folding boxes whose faces carry the drug's name, strength and count in real print.

A carton stands on its long edge (or on its end, the print turned to run up the long side), its two broad
faces (+x and -x of `write_box_obj`'s box, size (thickness x, width y, height z)) printed alike, so that it
reads from either side as real packs do: a colour band with the strength, the name as large as the face
allows, the pack count beneath. The narrow ends and the top carry the band colour and a line of small print.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_adapters.sim.meshes.obj_files import write_box_obj
from robot_adapters.sim.meshes.printed_text import face_canvas, font_of, print_line, stretched_into
from robot_adapters.sim.meshes.textures import _rgb_checked, atlas_cell
from robot_adapters.sim.meshes.triangles import BOX_FACE_UV_REGIONS

CARTON_TEXTURE_SIZE_PX: tuple[int, int] = (768, 1152)  # a 2 x 3 atlas of 384 px cells: ~4 texels per mm
CANVAS_COLUMNS_PX = 768  # faces are drawn at twice their cell's resolution, then filtered down
NAME_ROWS = (0.30, 0.64)  # the name's band on a broad face, in fractions of its height from the top
NAME_MARGIN = 0.06  # each side of the name, in fractions of the face's width


@dataclass(frozen=True)
class CartonPrint:
    """What is printed on a carton, and how."""

    name: str  # the drug's name, the words a reader must find
    strength: str = "200 mg"
    count: str = "24 tablets"
    font: str = "sans-bold"
    board_rgb: tuple[int, int, int] = (244, 244, 240)
    ink_rgb: tuple[int, int, int] = (24, 28, 40)
    band_rgb: tuple[int, int, int] = (30, 90, 170)

    def __post_init__(self) -> None:
        font_of(self.font)
        for what in ("board_rgb", "ink_rgb", "band_rgb"):
            _rgb_checked(what, getattr(self, what))


def _broad_face(printed: CartonPrint, width_m: float, height_m: float) -> np.ndarray:
    board = np.asarray(printed.board_rgb, np.float32)
    band = np.asarray(printed.band_rgb, np.float32)
    canvas = face_canvas(CANVAS_COLUMNS_PX, width_m, height_m, board)
    rows, cols = canvas.shape[:2]
    canvas[: int(0.22 * rows)] = band
    canvas[int(0.92 * rows) :] = band
    on_band = (250.0, 250.0, 250.0) if float(np.mean(band)) < 150 else (20.0, 20.0, 20.0)
    print_line(canvas, printed.strength, (0.25 * cols, 0.04 * rows, 0.75 * cols, 0.18 * rows), on_band, printed.font)
    margin = NAME_MARGIN * cols
    name_box = (margin, NAME_ROWS[0] * rows, cols - margin, NAME_ROWS[1] * rows)
    print_line(canvas, printed.name, name_box, printed.ink_rgb, printed.font)
    print_line(canvas, printed.count, (0.3 * cols, 0.70 * rows, 0.7 * cols, 0.84 * rows), printed.ink_rgb, "sans")
    return canvas


def _plain_face(printed: CartonPrint, width_m: float, height_m: float) -> np.ndarray:
    canvas = face_canvas(CANVAS_COLUMNS_PX, width_m, height_m, np.asarray(printed.board_rgb, np.float32))
    rows = canvas.shape[0]
    canvas[: int(0.22 * rows)] = np.asarray(printed.band_rgb, np.float32)
    return canvas


def carton_texture(printed: CartonPrint, size_xyz_m: Sequence[float], standing: bool = False) -> np.ndarray:
    """The atlas for `write_box_obj` of a carton of size (thickness, width, height): print at true proportions.
    `standing`: the carton stands on its end, its broad faces laid out along the long side (height) and turned
    a quarter round, so that the print runs up it."""
    thickness, width, height = (float(s) for s in size_xyz_m)
    rows, cols = CARTON_TEXTURE_SIZE_PX
    image = np.zeros((rows, cols, 3), np.float32)
    if standing:
        broad = np.ascontiguousarray(np.rot90(_broad_face(printed, height, width)))
    else:
        broad = _broad_face(printed, width, height)
    faces = {
        "+x": broad,
        "-x": broad,
        "+y": _plain_face(printed, thickness, height),
        "-y": _plain_face(printed, thickness, height),
        "+z": _plain_face(printed, thickness, width),
        "-z": _plain_face(printed, thickness, width),
    }
    for face in BOX_FACE_UV_REGIONS:
        rs, cs = atlas_cell(face, image.shape)
        image[rs, cs] = stretched_into((rs.stop - rs.start, cs.stop - cs.start), faces[face])
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def write_carton(directory, printed: CartonPrint, size_xyz_m: Sequence[float], standing: bool = False) -> tuple:
    """Write a printed carton; return its .obj path and the height of its centre of mass (a uniform box)."""
    texture = carton_texture(printed, size_xyz_m, standing)
    return write_box_obj(directory, "carton", size_xyz_m, texture), float(size_xyz_m[2]) / 2
