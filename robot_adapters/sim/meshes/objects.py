"""The objects placed in the simulated room, bottles, cans and distractors (cups, mugs, vases, boxes, books): from
kind, size and colour to a written file set and the height of its centre of mass."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from robot_adapters.sim.meshes.obj_files import write_box_obj, write_lathe_obj
from robot_adapters.sim.meshes.profiles import (
    bottle_profile,
    can_profile,
    cup_profile,
    lathe_centroid_z_m,
    mug_profile,
    vase_profile,
)
from robot_adapters.sim.meshes.textures import book_texture, bottle_texture, box_texture, plain_texture
from robot_adapters.sim.meshes.triangles import DEFAULT_SEGMENTS, mug_handle_mesh

DISTRACTOR_KINDS: tuple[str, ...] = ("cup", "mug", "vase", "box", "book")
CAN_METAL_RGB = (196, 199, 204)  # bare aluminium
# Footprints of the box-shaped distractors from (height, width): width is the longest side.
BOX_DEPTH_PER_WIDTH = 0.75
BOOK_DEPTH_PER_WIDTH = 0.7  # a book lies flat, its length along y, cover facing up


def write_bottle(
    directory: Path,
    shape: str,
    height_m: float,
    diameter_m: float,
    body_rgb: Sequence[int],
    label_rgb: Sequence[int],
    cap_rgb: Sequence[int],
    seed: int = 0,
    segments: int = DEFAULT_SEGMENTS,
) -> tuple[Path, float]:
    """Write a bottle; return its .obj path and the height of its centre of mass when full.

    Mesh and texture come from the same profile, so the label and cap land on their parts.
    """
    profile = bottle_profile(shape, height_m, diameter_m)
    texture = bottle_texture(body_rgb, label_rgb, cap_rgb, seed, part_v=profile.part_v_ranges())
    path = write_lathe_obj(directory, f"bottle_{shape}", profile, texture, segments)
    return path, lathe_centroid_z_m(profile)


def write_can(
    directory: Path,
    height_m: float,
    diameter_m: float,
    print_rgb: Sequence[int],
    seed: int = 0,
    segments: int = DEFAULT_SEGMENTS,
) -> tuple[Path, float]:
    """Write an empty drink can (printed wall, bare aluminium neck and lid); return its .obj path and the height
    of its centre of mass (empty, the mass is the metal's, spread like the surface: about mid-height)."""
    profile = can_profile(height_m, diameter_m)
    texture = bottle_texture(CAN_METAL_RGB, print_rgb, CAN_METAL_RGB, seed, part_v=profile.part_v_ranges())
    path = write_lathe_obj(directory, "can", profile, texture, segments)
    return path, profile.height_m / 2


def write_distractor(
    directory: Path,
    kind: str,
    height_m: float,
    width_m: float,
    rgb: Sequence[int],
    seed: int = 0,
    segments: int = DEFAULT_SEGMENTS,
) -> tuple[Path, float]:
    """Write a cup, mug, vase, box or book; return its .obj path and its centre-of-mass height.

    `width_m` is the diameter of round objects (a mug's without its handle) and the longest side of
    a box or book. A book lies flat: `height_m` is its thickness.
    """
    if kind == "cup":
        profile = cup_profile(height_m, width_m)
        path = write_lathe_obj(directory, "cup", profile, plain_texture(rgb, seed), segments)
        return path, lathe_centroid_z_m(profile)
    if kind == "mug":
        profile = mug_profile(height_m, width_m)
        handle = mug_handle_mesh(height_m, width_m)
        path = write_lathe_obj(directory, "mug", profile, plain_texture(rgb, seed), segments, [("handle", handle)])
        return path, lathe_centroid_z_m(profile)
    if kind == "vase":
        profile = vase_profile(height_m, width_m)
        path = write_lathe_obj(directory, "vase", profile, plain_texture(rgb, seed), segments)
        return path, lathe_centroid_z_m(profile)
    if kind == "box":
        size = (width_m, BOX_DEPTH_PER_WIDTH * width_m, height_m)
        return write_box_obj(directory, "box", size, box_texture(rgb, seed)), height_m / 2
    if kind == "book":
        size = (BOOK_DEPTH_PER_WIDTH * width_m, width_m, height_m)
        return write_box_obj(directory, "book", size, book_texture(rgb, seed)), height_m / 2
    raise ValueError(f"unknown distractor kind {kind!r}; valid kinds: {', '.join(DISTRACTOR_KINDS)}")
