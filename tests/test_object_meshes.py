"""Procedural object meshes: bottles and distractors of the asked size, loadable and textured in pybullet."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from backend.util.images import read_image
from backend.util.quiet_import import import_quietly
from robot_adapters.sim import meshes as om

pybullet = import_quietly("pybullet")

MM = 0.001
# pybullet pads every body's AABB by its contact margin on each side.
PYBULLET_AABB_PADDING_M = 0.002
BODY_RGB = (205, 215, 212)
LABEL_RGB = (200, 30, 40)
CAP_RGB = (30, 70, 200)
# The default sizes plus the extremes of the scenario's bottle ranges.
BOTTLE_SIZES_M = [*om.BOTTLE_DEFAULT_SIZES_M.values(), (0.16, 0.05), (0.21, 0.065), (0.22, 0.07), (0.15, 0.045)]
DISTRACTORS = [
    ("cup", 0.09, 0.08),
    ("mug", 0.10, 0.085),
    ("vase", 0.22, 0.10),
    ("box", 0.12, 0.15),
    ("book", 0.04, 0.22),
]


@pytest.fixture
def client():
    cid = pybullet.connect(pybullet.DIRECT)
    yield cid
    pybullet.disconnect(cid)


def _signed_volume_m3(mesh: om.TriangleMesh) -> float:
    """Divergence theorem: positive iff the closed surface is wound counter-clockwise from outside."""
    v = mesh.vertices_m[mesh.triangles]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _chroma_class(rgb: np.ndarray, references: dict[str, tuple[int, int, int]], tolerance: float = 0.09) -> np.ndarray:
    """Name of the reference colour each pixel is a shade of ('' for none): shading changes brightness, not chroma."""
    pixels = rgb.reshape(-1, 3).astype(float)
    chroma = pixels / (pixels.sum(axis=1, keepdims=True) + 1e-9)
    names = list(references)
    refs = np.array([references[n] for n in names], float)
    refs /= refs.sum(axis=1, keepdims=True)
    distance = np.linalg.norm(chroma[:, None, :] - refs[None, :, :], axis=2)
    best = distance.argmin(axis=1)
    out = np.array(names, dtype=object)[best]
    out[distance.min(axis=1) > tolerance] = ""
    return out.reshape(rgb.shape[:-1])


# ----------------------------------------------------------------------------------------------
# Profiles


@pytest.mark.parametrize("size", BOTTLE_SIZES_M, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_each_bottle_shape_has_the_asked_height_and_widest_diameter(shape, size):
    height, diameter = size
    profile = om.bottle_profile(shape, height, diameter)
    assert profile.height_m == pytest.approx(height, abs=1 * MM)
    assert 2 * profile.max_radius_m == pytest.approx(diameter, abs=1 * MM)
    assert min(profile.heights_m) == 0.0  # the origin is on the table


@pytest.mark.parametrize("size", BOTTLE_SIZES_M, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_bottle_volume_is_plausible_for_its_size(shape, size):
    height, diameter = size
    bounding_cylinder_m3 = math.pi * (diameter / 2) ** 2 * height
    fill = om.lathe_volume_m3(om.bottle_profile(shape, height, diameter)) / bounding_cylinder_m3
    assert 0.6 < fill < 0.92  # a real bottle fills most of its bounding cylinder, never all of it


@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_default_bottles_are_of_the_small_bottle_class(shape):
    volume_l = om.lathe_volume_m3(om.bottle_profile(shape, *om.BOTTLE_DEFAULT_SIZES_M[shape])) * 1000
    assert 0.2 <= volume_l <= 0.3


@pytest.mark.parametrize("size", BOTTLE_SIZES_M, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_every_bottle_has_body_shoulder_neck_and_a_cap_wider_than_the_neck(shape, size):
    profile = om.bottle_profile(shape, *size)
    parts = profile.parts
    order = ["body", "shoulder", "neck", "cap"]
    assert [parts[a][1] for a in order[:-1]] == [parts[b][0] for b in order[1:]]  # contiguous, bottom to top
    assert parts["body"][0] == 0.0 and parts["cap"][1] == pytest.approx(profile.height_m)
    assert parts["body"][0] < parts["label"][0] < parts["label"][1] < parts["body"][1]  # the label is on the body

    r = np.array(profile.radii_m)
    z = np.array(profile.heights_m)

    def radius_halfway_up(part: str) -> float:
        return float(np.interp(sum(parts[part]) / 2, z, r))  # z never falls on a closed profile

    cap_height = parts["cap"][1] - parts["cap"][0]
    assert 0.015 - 1e-9 <= cap_height <= 0.025 + 1e-9
    assert radius_halfway_up("cap") > radius_halfway_up("neck") + 1 * MM
    assert radius_halfway_up("neck") < 0.6 * radius_halfway_up("body")


@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_bottle_profiles_are_closed(shape):
    profile = om.bottle_profile(shape, *om.BOTTLE_DEFAULT_SIZES_M[shape])
    assert (profile.radii_m[0], profile.heights_m[0]) == (0.0, 0.0)
    assert (profile.radii_m[-1], profile.heights_m[-1]) == (0.0, pytest.approx(profile.height_m))
    assert not profile.is_open


@pytest.mark.parametrize(
    ("make", "height", "diameter"),
    [(om.cup_profile, 0.09, 0.08), (om.mug_profile, 0.10, 0.085), (om.vase_profile, 0.22, 0.10)],
    ids=["cup", "mug", "vase"],
)
def test_vessels_have_the_asked_size_an_open_top_and_an_inside(make, height, diameter):
    profile = make(height, diameter)
    assert profile.height_m == pytest.approx(height, abs=1 * MM)
    assert 2 * profile.max_radius_m == pytest.approx(diameter, abs=1 * MM)
    assert (profile.radii_m[0], profile.heights_m[0]) == (0.0, 0.0)
    assert profile.radii_m[-1] == 0.0  # ends on the axis, at the centre of the inner floor
    assert profile.is_open
    assert 0.0 < profile.heights_m[-1] < 0.8 * height
    # Walls, not a solid: well under the volume the outside encloses.
    assert om.lathe_volume_m3(profile) < 0.8 * math.pi * (diameter / 2) ** 2 * height


def test_lathe_volume_is_exact_for_a_cylinder_and_a_cone():
    cylinder = om.LatheProfile((0.0, 0.03, 0.03, 0.0), (0.0, 0.0, 0.1, 0.1))
    cone = om.LatheProfile((0.0, 0.03, 0.0), (0.0, 0.0, 0.1))
    assert om.lathe_volume_m3(cylinder) == pytest.approx(math.pi * 0.03**2 * 0.1, rel=1e-12)
    assert om.lathe_volume_m3(cone) == pytest.approx(math.pi * 0.03**2 * 0.1 / 3, rel=1e-12)
    assert om.lathe_centroid_z_m(cylinder) == pytest.approx(0.05, rel=1e-12)
    assert om.lathe_centroid_z_m(cone) == pytest.approx(0.025, rel=1e-12)


def test_part_v_ranges_give_boundary_discs_to_the_part_they_close():
    # A cylinder with a cap band: the top disc must belong to the cap, the bottom disc to the body.
    profile = om.LatheProfile((0.0, 0.03, 0.03, 0.0), (0.0, 0.0, 0.1, 0.1), {"body": (0.0, 0.08), "cap": (0.08, 0.1)})
    v = profile.part_v_ranges()
    total = 0.03 + 0.1 + 0.03
    assert v["body"] == pytest.approx((0.0, (0.03 + 0.08) / total))
    assert v["cap"] == pytest.approx(((0.03 + 0.08) / total, 1.0))


# ----------------------------------------------------------------------------------------------
# Meshes


def _all_meshes() -> list[tuple[str, om.TriangleMesh, float | None]]:
    """(name, mesh, the volume it should enclose, or None where it is not closed by construction)."""
    out = []
    for shape in om.BOTTLE_SHAPES:
        out.append((shape, om.bottle_profile(shape, *om.BOTTLE_DEFAULT_SIZES_M[shape]), None))
    out += [("cup", om.cup_profile(), None), ("mug", om.mug_profile(), None), ("vase", om.vase_profile(), None)]
    meshes = []
    for name, profile, _ in out:
        segments = om.DEFAULT_SEGMENTS
        # A revolved polygon encloses n sin(2 pi / n) / (2 pi) of the true solid of revolution.
        polygon = segments * math.sin(2 * math.pi / segments) / (2 * math.pi)
        meshes.append((name, om.lathe_mesh(profile, segments), om.lathe_volume_m3(profile) * polygon))
    meshes.append(("box", om.box_mesh((0.1, 0.2, 0.3)), 0.1 * 0.2 * 0.3))
    meshes.append(("mug handle", om.mug_handle_mesh(), None))
    return meshes


@pytest.mark.parametrize(("name", "mesh", "volume"), _all_meshes(), ids=lambda x: x if isinstance(x, str) else "")
def test_meshes_are_wound_counter_clockwise_with_outward_normals(name, mesh, volume):
    v = mesh.vertices_m[mesh.triangles]
    face_normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert np.all(np.linalg.norm(face_normals, axis=1) > 0), "degenerate triangles"
    # Each triangle's winding agrees with the normals of its vertices...
    agreement = np.einsum("ij,ij->i", face_normals, mesh.normals[mesh.triangles].sum(axis=1))
    assert np.all(agreement > 0)
    assert np.allclose(np.linalg.norm(mesh.normals, axis=1), 1.0)
    # ...and the whole surface is outward: it encloses a positive volume.
    assert _signed_volume_m3(mesh) > 0
    if volume is not None:
        assert _signed_volume_m3(mesh) == pytest.approx(volume, rel=1e-3)


def test_lathe_mesh_uvs_are_in_the_unit_square_and_the_seam_is_duplicated():
    profile = om.bottle_profile("water", *om.BOTTLE_DEFAULT_SIZES_M["water"])
    mesh = om.lathe_mesh(profile, 24)
    assert mesh.uvs.min() >= 0.0 and mesh.uvs.max() <= 1.0
    # Off the axis, every vertex at u = 0 has a twin at the same place and v with u = 1.
    off_axis = np.hypot(mesh.vertices_m[:, 0], mesh.vertices_m[:, 1]) > 1e-9
    start = np.nonzero(off_axis & (mesh.uvs[:, 0] == 0.0))[0]
    end = np.nonzero(off_axis & (mesh.uvs[:, 0] == 1.0))[0]
    assert len(start) == len(end) > 0
    assert np.allclose(mesh.vertices_m[start], mesh.vertices_m[end], atol=1e-12)
    assert np.allclose(mesh.uvs[start, 1], mesh.uvs[end, 1])


@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_label_and_cap_colours_are_mapped_onto_the_label_and_cap_heights(shape):
    height, diameter = om.BOTTLE_DEFAULT_SIZES_M[shape]
    profile = om.bottle_profile(shape, height, diameter)
    mesh = om.lathe_mesh(profile)
    texture = om.bottle_texture(BODY_RGB, LABEL_RGB, CAP_RGB, seed=3, part_v=profile.part_v_ranges())
    # The mesh's own (z, v) along its u = 0 seam, up the outside.
    seam = np.nonzero(mesh.uvs[:, 0] == 0.0)[0]
    z_seam, v_seam = mesh.vertices_m[seam, 2], mesh.uvs[seam, 1]
    rising = np.concatenate([[True], np.diff(z_seam) > 0])
    z_seam, v_seam = z_seam[rising], v_seam[rising]
    refs = {"body": BODY_RGB, "label": LABEL_RGB, "cap": CAP_RGB}
    rows, cols = texture.shape[:2]

    def colours_at(z0: float, z1: float) -> np.ndarray:
        z = np.linspace(z0, z1, 12)
        v = np.interp(z, z_seam, v_seam)
        r = np.clip(((1.0 - v) * rows).astype(int), 0, rows - 1)
        return _chroma_class(texture[r][:, ::4], refs)

    label0, label1 = profile.parts["label"]
    margin = 0.15 * (label1 - label0)  # clear of the label's edge stripes
    assert np.mean(colours_at(label0 + margin, label1 - margin) == "label") > 0.6
    cap0, cap1 = profile.parts["cap"]
    assert np.all(colours_at(cap0 + 1 * MM, cap1 - 1 * MM) == "cap")
    assert np.all(colours_at(profile.parts["neck"][0] + 1 * MM, profile.parts["neck"][1] - 1 * MM) != "cap")
    assert np.mean(colours_at(*profile.parts["shoulder"]) == "body") > 0.8


# ----------------------------------------------------------------------------------------------
# Files and pybullet


def test_writer_produces_obj_mtl_and_png_with_a_relative_texture_path(tmp_path):
    obj, _ = om.write_bottle(tmp_path, "water", 0.17, 0.052, BODY_RGB, LABEL_RGB, CAP_RGB, seed=1)
    mtl, png = obj.with_suffix(".mtl"), obj.with_suffix(".png")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([obj.name, mtl.name, png.name])
    assert f"mtllib {mtl.name}" in obj.read_text().splitlines()
    assert f"map_Kd {png.name}" in mtl.read_text().splitlines()  # bare file name: the set can move
    image = read_image(png)
    assert image.dtype == np.uint8 and image.shape == (*om.BOTTLE_TEXTURE_SIZE_PX, 3)


def _loaded_extents(client: int, obj: Path, com_offset_m=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    assert pybullet.createVisualShape(pybullet.GEOM_MESH, fileName=str(obj), physicsClientId=client) >= 0
    assert pybullet.createCollisionShape(pybullet.GEOM_MESH, fileName=str(obj), physicsClientId=client) >= 0
    position = np.array([0.3, -0.2, 0.7])
    body = om.load_textured_body(client, obj, 0.1, position, com_offset_m=com_offset_m)
    lower, upper = (np.array(b) for b in pybullet.getAABB(body, physicsClientId=client))
    return lower + PYBULLET_AABB_PADDING_M - position, upper - PYBULLET_AABB_PADDING_M - position


@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_bottle_files_load_in_pybullet_at_the_asked_size(client, tmp_path, shape):
    height, diameter = om.BOTTLE_DEFAULT_SIZES_M[shape]
    obj, com_z = om.write_bottle(tmp_path, shape, height, diameter, BODY_RGB, LABEL_RGB, CAP_RGB)
    assert 0.3 * height < com_z < 0.5 * height  # a full bottle's weight sits low
    for com_offset in ((0.0, 0.0, 0.0), (0.0, 0.0, com_z)):
        lower, upper = _loaded_extents(client, obj, com_offset)
        radius = diameter / 2
        assert lower == pytest.approx([-radius, -radius, 0.0], abs=2 * MM)
        assert upper == pytest.approx([radius, radius, height], abs=2 * MM)


@pytest.mark.parametrize(("kind", "height", "width"), DISTRACTORS, ids=[d[0] for d in DISTRACTORS])
def test_distractor_files_load_in_pybullet_at_the_asked_size(client, tmp_path, kind, height, width):
    obj, com_z = om.write_distractor(tmp_path, kind, height, width, (120, 90, 60), seed=2)
    assert 0.0 < com_z < height
    lower, upper = _loaded_extents(client, obj)
    assert lower[2] == pytest.approx(0.0, abs=2 * MM) and upper[2] == pytest.approx(height, abs=2 * MM)
    extent = upper[:2] - lower[:2]
    if kind in ("cup", "vase"):
        assert extent == pytest.approx([width, width], abs=2 * MM)
    elif kind == "mug":  # the handle stands out on +x
        assert extent[1] == pytest.approx(width, abs=2 * MM)
        assert lower[0] == pytest.approx(-width / 2, abs=2 * MM)
        assert width / 2 + 0.01 < upper[0] < width / 2 + 0.04
    else:  # the longest side is the asked width
        assert max(extent) == pytest.approx(width, abs=2 * MM)


def test_mug_handle_is_its_own_part_of_the_obj(tmp_path):
    obj, _ = om.write_distractor(tmp_path, "mug", 0.1, 0.085, (40, 90, 160))
    groups = [line for line in obj.read_text().splitlines() if line.startswith("o ")]
    assert groups == ["o body", "o handle"]  # pybullet gives each its own convex hull


def test_load_textured_body_refuses_a_mesh_whose_texture_is_missing(client, tmp_path):
    obj, _ = om.write_bottle(tmp_path, "soda", 0.165, 0.05, BODY_RGB, LABEL_RGB, CAP_RGB)
    obj.with_suffix(".png").unlink()
    with pytest.raises(FileNotFoundError, match="texture"):
        om.load_textured_body(client, obj, 0.1, (0, 0, 0))


def _render_bottle(client: int, obj: Path, yaw_rad: float) -> tuple[np.ndarray, np.ndarray, int]:
    orientation = pybullet.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
    body = om.load_textured_body(client, obj, 0.0, (0.0, 0.0, 0.0), orientation)
    view = pybullet.computeViewMatrix([0.0, -0.5, 0.09], [0.0, 0.0, 0.09], [0.0, 0.0, 1.0])
    projection = pybullet.computeProjectionMatrixFOV(60.0, 320 / 240, 0.01, 5.0)
    _, _, rgba, _, seg = pybullet.getCameraImage(
        320, 240, view, projection, renderer=pybullet.ER_TINY_RENDERER, physicsClientId=client
    )
    rgb = np.asarray(rgba, np.uint8).reshape(240, 320, 4)[:, :, :3]
    return rgb, np.asarray(seg).reshape(240, 320), body


@pytest.mark.parametrize("yaw_rad", [0.0, math.pi], ids=["logo-side", "back"])
@pytest.mark.parametrize("shape", om.BOTTLE_SHAPES)
def test_rendered_bottle_shows_its_cap_above_its_label_without_extra_texture_calls(client, tmp_path, shape, yaw_rad):
    # Only the .mtl carries the texture: no loadTexture / changeVisualShape is needed for TinyRenderer.
    height, diameter = om.BOTTLE_DEFAULT_SIZES_M[shape]
    obj, _ = om.write_bottle(tmp_path, shape, height, diameter, BODY_RGB, LABEL_RGB, CAP_RGB, seed=5)
    rgb, seg, body = _render_bottle(client, obj, yaw_rad)
    mask = seg == body
    rows = np.nonzero(mask.any(axis=1))[0]
    focal_px = 120 / math.tan(math.radians(30))
    assert rows.max() - rows.min() + 1 == pytest.approx(height / 0.5 * focal_px, rel=0.12)

    classes = _chroma_class(rgb, {"body": BODY_RGB, "label": LABEL_RGB, "cap": CAP_RGB})
    label_rows = np.nonzero(mask & (classes == "label"))[0]
    cap_rows = np.nonzero(mask & (classes == "cap"))[0]
    assert len(label_rows) > 150 and len(cap_rows) > 15
    assert np.percentile(cap_rows, 95) < np.percentile(label_rows, 5)  # image rows grow downwards
    assert cap_rows.min() - rows.min() <= 2  # the cap is the top of the bottle
    assert not np.any(~mask & (classes == "cap"))  # and nothing else is cap-coloured


# ----------------------------------------------------------------------------------------------
# Determinism and caching


def _write_reference_bottle(directory: Path, **changes) -> Path:
    args = {
        "shape": "flask",
        "height_m": 0.15,
        "diameter_m": 0.06,
        "body_rgb": BODY_RGB,
        "label_rgb": LABEL_RGB,
        "cap_rgb": CAP_RGB,
        "seed": 4,
        "segments": 32,
    } | changes
    return om.write_bottle(directory, **args)[0]


def test_same_parameters_give_byte_identical_files(tmp_path):
    first = _write_reference_bottle(tmp_path / "a")
    second = _write_reference_bottle(tmp_path / "b")
    assert first.name == second.name
    for suffix in (".obj", ".mtl", ".png"):
        assert first.with_suffix(suffix).read_bytes() == second.with_suffix(suffix).read_bytes()


@pytest.mark.parametrize(
    "change",
    [
        {"seed": 5},
        {"height_m": 0.151},
        {"diameter_m": 0.061},
        {"shape": "water"},
        {"label_rgb": (200, 30, 41)},
        {"cap_rgb": (0, 0, 0)},
        {"body_rgb": (1, 2, 3)},
        {"segments": 33},
    ],
    ids=lambda c: next(iter(c)),
)
def test_different_parameters_give_different_file_names(tmp_path, change):
    assert _write_reference_bottle(tmp_path, **change).name != _write_reference_bottle(tmp_path).name


def test_box_files_differ_by_size_and_texture(tmp_path):
    texture = om.box_texture((186, 146, 98), 1)
    a = om.write_box_obj(tmp_path, "box", (0.1, 0.2, 0.3), texture)
    assert om.write_box_obj(tmp_path, "box", (0.1, 0.2, 0.3), texture) == a
    assert om.write_box_obj(tmp_path, "box", (0.1, 0.2, 0.31), texture) != a
    assert om.write_box_obj(tmp_path, "box", (0.1, 0.2, 0.3), om.box_texture((186, 146, 98), 2)) != a


@pytest.mark.parametrize(
    "make",
    [
        lambda seed: om.bottle_texture(BODY_RGB, LABEL_RGB, CAP_RGB, seed),
        lambda seed: om.plain_texture((90, 120, 150), seed),
        lambda seed: om.wood_texture(seed),
        lambda seed: om.book_texture((30, 70, 120), seed),
        lambda seed: om.box_texture((186, 146, 98), seed),
        lambda seed: om.floor_texture(seed),
    ],
    ids=["bottle", "plain", "wood", "book", "box", "floor"],
)
def test_textures_are_rgb_images_determined_by_their_seed(make):
    image = make(11)
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert np.array_equal(image, make(11))
    assert not np.array_equal(image, make(12))


def test_plain_texture_stays_close_to_its_colour():
    image = om.plain_texture((90, 120, 150), 0).astype(float)
    assert image.reshape(-1, 3).mean(axis=0) == pytest.approx([90, 120, 150], abs=3)
    assert image.std(axis=(0, 1)).max() < 8


def test_book_cover_is_on_top_and_pages_are_on_the_sides():
    texture = om.book_texture((30, 70, 120), 0)
    mesh = om.box_mesh((0.15, 0.22, 0.03))
    rows, cols = texture.shape[:2]

    def face_colour(normal: tuple[float, float, float]) -> np.ndarray:
        on_face = np.all(np.isclose(mesh.normals, normal), axis=1)
        u0, v0 = mesh.uvs[on_face].min(axis=0)
        u1, v1 = mesh.uvs[on_face].max(axis=0)
        cell = texture[int((1 - v1) * rows) : int((1 - v0) * rows), int(u0 * cols) : int(u1 * cols)]
        return np.median(cell.reshape(-1, 3), axis=0)

    assert face_colour((0, 0, 1)) == pytest.approx([30, 70, 120], abs=12)  # front cover
    for side in ((1, 0, 0), (0, 1, 0), (0, -1, 0)):
        assert min(face_colour(side)) > 180  # off-white page edges


def test_generating_a_bottle_takes_well_under_50_ms(tmp_path):
    timings = []
    for i in range(5):
        start = time.perf_counter()
        om.write_bottle(tmp_path / str(i), "water", 0.17, 0.052, BODY_RGB, LABEL_RGB, CAP_RGB, seed=i)
        timings.append(time.perf_counter() - start)
    assert min(timings) < 0.05


# ----------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: om.bottle_profile("wine", 0.17, 0.05), "valid shapes: water, soda, flask, slim"),
        (lambda: om.bottle_profile("water", -0.17, 0.05), "bottle height must be positive"),
        (lambda: om.bottle_profile("water", 0.17, float("nan")), "bottle diameter must be a finite number"),
        (lambda: om.bottle_profile("water", float("inf"), 0.05), "bottle height must be a finite number"),
        (lambda: om.bottle_profile("water", 0.17, 0.3), "must be within"),
        (lambda: om.bottle_profile("water", 0.1, 0.07), "too wide"),
        (lambda: om.cup_profile(0.09, -0.08), "cup diameter must be positive"),
        (lambda: om.box_mesh((0.1, 0.0, 0.2)), "box size y must be positive"),
        (lambda: om.write_distractor(Path("/nonexistent"), "plate", 0.02, 0.2, (1, 2, 3)), "valid kinds"),
        (lambda: om.LatheProfile((0.0, 0.03, 0.0), (0.0, 0.1)), "3 radii but 2 heights"),
        (lambda: om.LatheProfile((0.0, -0.03, 0.0), (0.0, 0.0, 0.1)), "radii must be >= 0"),
        (lambda: om.LatheProfile((0.0, float("nan"), 0.0), (0.0, 0.0, 0.1)), "finite"),
        (lambda: om.LatheProfile((0.0, 0.03, 0.03, 0.0), (0.0, 0.1, 0.05, 0.1)), "must not decrease"),
        (lambda: om.LatheProfile((0.01, 0.03, 0.0), (0.0, 0.0, 0.1)), "bottom centre"),
        (lambda: om.LatheProfile((0.0, 0.03, 0.02), (0.0, 0.0, 0.1)), "end on the axis"),
        (lambda: om.LatheProfile((0.0, 0.03, 0.0), (0.0, 0.0, 0.1), {"cap": (0.09, 0.2)}), "part 'cap'"),
        (lambda: om.lathe_mesh(om.cup_profile(), segments=3), "segments"),
        (lambda: om.bottle_texture((0, 0, 300), LABEL_RGB, CAP_RGB, 0), "body_rgb"),
        (
            lambda: om.write_box_obj(Path("/nonexistent"), "a/b", (0.1, 0.1, 0.1), om.plain_texture((1, 2, 3), 0)),
            "name",
        ),
    ],
    ids=lambda x: x if isinstance(x, str) else "",
)
def test_bad_input_is_refused_with_a_clear_message(call, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        call()
