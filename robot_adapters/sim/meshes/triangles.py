"""Triangle meshes with normals and texture coordinates: a revolved profile, a mug handle, a box.

The box's faces map onto a 3 x 2 texture atlas (`BOX_FACE_UV_REGIONS`), which the box textures paint.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from robot_adapters.sim.meshes.profiles import LatheProfile, check_size, vessel_size

BOX_SIZE_RANGE_M: tuple[float, float] = (0.001, 20.0)  # from a book cover's thickness to a floor slab

DEFAULT_SEGMENTS = 32
SEGMENTS_RANGE: tuple[int, int] = (8, 256)
# Profile corners sharper than this get split vertices so the edge renders crisp instead of smeared.
CREASE_ANGLE_DEG = 35.0

# Where each face of a box lands in its texture, as (u0, v0, u1, v1): a 3 x 2 grid, positive faces
# in the top row. Cells are inset by a texel so filtering never bleeds one face into the next.
BOX_CELL_INSET = 1.0 / 256.0
BOX_FACE_UV_REGIONS: Mapping[str, tuple[float, float, float, float]] = MappingProxyType(
    {
        face: (
            col / 3 + BOX_CELL_INSET,
            v0 + BOX_CELL_INSET,
            (col + 1) / 3 - BOX_CELL_INSET,
            v0 + 0.5 - BOX_CELL_INSET,
        )
        for faces, v0 in ((("+x", "+y", "+z"), 0.5), (("-x", "-y", "-z"), 0.0))
        for col, face in enumerate(faces)
    }
)


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """Triangles with per-vertex normals and texture coordinates, counter-clockwise seen from outside."""

    vertices_m: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3), unit length, pointing out of the object
    uvs: np.ndarray  # (N, 2), in [0, 1]
    triangles: np.ndarray  # (M, 3) vertex indices


def _segments_checked(segments: int) -> int:
    if int(segments) != segments or not SEGMENTS_RANGE[0] <= segments <= SEGMENTS_RANGE[1]:
        raise ValueError(f"segments must be an integer within {SEGMENTS_RANGE[0]}..{SEGMENTS_RANGE[1]}, got {segments}")
    return int(segments)


def lathe_mesh(profile: LatheProfile, segments: int = DEFAULT_SEGMENTS) -> TriangleMesh:
    """Revolve a profile into a mesh: u around the axis, v along the profile (arc length)."""
    segments = _segments_checked(segments)
    r = np.array(profile.radii_m)
    z = np.array(profile.heights_m)
    v = profile.arc_length_v()
    dr, dz = np.diff(r), np.diff(z)
    length = np.hypot(dr, dz)
    # Outward normal of each profile segment in the (r, z) half-plane (the profile runs with the
    # solid on its left, so the outside is to its right).
    seg_normal = np.stack([dz / length, -dr / length], axis=1)

    # One ring of vertices per profile point, two where the profile turns sharply (a crease).
    ring_r: list[float] = []
    ring_z: list[float] = []
    ring_v: list[float] = []
    ring_n: list[np.ndarray] = []
    ring_in: list[int] = []  # ring that ends segment i-1 at point i
    ring_out: list[int] = []  # ring that starts segment i at point i
    cos_crease = math.cos(math.radians(CREASE_ANGLE_DEG))
    n_points = len(r)
    for i in range(n_points):
        before = seg_normal[i - 1] if i > 0 else None
        after = seg_normal[i] if i < n_points - 1 else None
        if before is not None and after is not None and float(np.dot(before, after)) >= cos_crease:
            normals = [before + after]
        else:
            normals = [n for n in (before, after) if n is not None]
        first = len(ring_r)
        for n in normals:
            ring_r.append(r[i])
            ring_z.append(z[i])
            ring_v.append(v[i])
            ring_n.append(n / np.hypot(*n))
        ring_in.append(first)
        ring_out.append(len(ring_r) - 1)

    columns = segments + 1  # the seam column is duplicated (u = 0 and u = 1) so textures wrap cleanly
    theta = np.linspace(0.0, 2 * math.pi, columns)
    theta[-1] = 0.0  # exactly the first column's position, so the seam has no crack
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    rr, zz, vv = np.array(ring_r), np.array(ring_z), np.array(ring_v)
    nn = np.array(ring_n)
    vertices = np.stack(
        [rr[:, None] * cos_t[None, :], rr[:, None] * sin_t[None, :], np.broadcast_to(zz[:, None], (len(rr), columns))],
        axis=-1,
    ).reshape(-1, 3)
    normals = np.stack(
        [
            nn[:, 0, None] * cos_t[None, :],
            nn[:, 0, None] * sin_t[None, :],
            np.broadcast_to(nn[:, 1, None], (len(rr), columns)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    u = np.linspace(0.0, 1.0, columns)
    u_rings = np.broadcast_to(u, (len(rr), columns)).copy()
    # On the axis every column is one point; centring u per fan triangle keeps its texture square.
    u_rings[rr == 0.0] = np.minimum(u + 0.5 / segments, 1.0)
    uvs = np.stack([u_rings, np.broadcast_to(vv[:, None], (len(rr), columns))], axis=-1).reshape(-1, 2)

    j = np.arange(segments)
    tris: list[np.ndarray] = []
    for i in range(n_points - 1):
        a, b = ring_out[i], ring_in[i + 1]
        a0, a1 = a * columns + j, a * columns + j + 1
        b0, b1 = b * columns + j, b * columns + j + 1
        if r[i] > 0.0:  # on the axis this triangle would have no area
            tris.append(np.stack([a0, a1, b1], axis=1))
        if r[i + 1] > 0.0:
            tris.append(np.stack([a0, b1, b0], axis=1))
    return TriangleMesh(vertices, normals, uvs, np.concatenate(tris).astype(np.int64))


def mug_handle_mesh(
    height_m: float = 0.095,
    diameter_m: float = 0.082,
    uv_region: tuple[float, float, float, float] = (0.0, 0.45, 1.0, 0.55),
    tube_segments: int = 12,
    path_segments: int = 24,
) -> TriangleMesh:
    """C-shaped handle on the +x side of a `mug_profile` of the same size.

    Its ends sink into the mug wall so no gap shows. It is a closed tube; `uv_region` (u0, v0, u1,
    v1) is the patch of the mug texture it samples, by default a strip of the outer wall.
    """
    height, diameter = vessel_size("mug", height_m, diameter_m)
    radius = diameter / 2
    wall = float(np.clip(0.06 * diameter, 0.004, 0.007))
    reach = 0.42 * radius  # how far the handle stands out of the wall
    half_span = 0.30 * height  # half the handle's vertical extent along the wall
    z_mid = 0.52 * height
    width_half = float(np.clip(0.16 * radius, 0.005, 0.009))  # across the handle (y)
    depth_half = 0.65 * width_half  # in the handle's plane: an oval, flatter section, like real mugs
    x_root = radius - wall / 2

    phi = np.linspace(math.pi / 2, -math.pi / 2, path_segments + 1)  # from the top attachment down
    c = np.cos(phi)
    centre = np.stack(
        [x_root + (radius - x_root + reach) * c**0.6, np.zeros_like(phi), z_mid + half_span * np.sin(phi)], 1
    )
    tangent = np.gradient(centre, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    across = np.array([0.0, 1.0, 0.0])
    inplane = np.cross(across, tangent)  # perpendicular to the path, within the handle's plane

    psi = np.linspace(0.0, 2 * math.pi, tube_segments + 1)
    psi[-1] = 0.0
    cs, sn = np.cos(psi), np.sin(psi)
    # Ellipse section: point = centre + a cos(psi) N + b sin(psi) B, normal ~ cos/a N + sin/b B.
    pos = (
        centre[:, None, :]
        + depth_half * cs[None, :, None] * inplane[:, None, :]
        + width_half * sn[None, :, None] * across[None, None, :]
    )
    nrm = (cs[None, :, None] / depth_half) * inplane[:, None, :] + (sn[None, :, None] / width_half) * across[
        None, None, :
    ]
    nrm /= np.linalg.norm(nrm, axis=2, keepdims=True)
    u0, v0, u1, v1 = uv_region
    uu = np.broadcast_to(np.linspace(u0, u1, tube_segments + 1)[None, :], (path_segments + 1, tube_segments + 1))
    vv = np.broadcast_to(np.linspace(v1, v0, path_segments + 1)[:, None], (path_segments + 1, tube_segments + 1))
    cols = tube_segments + 1
    vertices = pos.reshape(-1, 3)
    normals = nrm.reshape(-1, 3)
    uvs = np.stack([uu, vv], axis=-1).reshape(-1, 2)
    k = np.arange(tube_segments)
    tris = []
    for i in range(path_segments):
        a0, a1 = i * cols + k, i * cols + k + 1
        b0, b1 = (i + 1) * cols + k, (i + 1) * cols + k + 1
        tris += [np.stack([a0, b1, b0], 1), np.stack([a0, a1, b1], 1)]
    # End caps: flat fans facing back along the path, so the tube is closed.
    extra_v, extra_n, extra_uv = [], [], []
    for station, sign in ((0, -1.0), (path_segments, 1.0)):
        base = len(vertices) + len(extra_v)
        ring = pos[station, :tube_segments]
        extra_v += [centre[station], *ring]
        extra_n += [sign * tangent[station]] * (tube_segments + 1)
        extra_uv += [((u0 + u1) / 2, (v0 + v1) / 2)] * (tube_segments + 1)
        ring_idx = base + 1 + k
        nxt = base + 1 + (k + 1) % tube_segments
        tris.append(
            np.stack([np.full_like(k, base), nxt, ring_idx] if sign < 0 else [np.full_like(k, base), ring_idx, nxt], 1)
        )
    return TriangleMesh(
        np.vstack([vertices, np.array(extra_v)]),
        np.vstack([normals, np.array(extra_n)]),
        np.vstack([uvs, np.array(extra_uv)]),
        np.concatenate(tris).astype(np.int64),
    )


# For each box face: outward axis, then the axes that texture u and v follow, chosen so a viewer
# outside sees the face's image upright (v up the side faces; +y "up" on the top and bottom).
_BOX_FACE_AXES: Mapping[str, tuple[tuple[int, int], tuple[int, int], tuple[int, int]]] = MappingProxyType(
    {
        "+x": ((0, 1), (1, 1), (2, 1)),
        "-x": ((0, -1), (1, -1), (2, 1)),
        "+y": ((1, 1), (0, -1), (2, 1)),
        "-y": ((1, -1), (0, 1), (2, 1)),
        "+z": ((2, 1), (0, 1), (1, 1)),
        "-z": ((2, -1), (0, -1), (1, 1)),
    }
)


def box_mesh(size_xyz_m: Sequence[float]) -> TriangleMesh:
    """Box with its origin at the centre of its bottom face; each face samples its BOX_FACE_UV_REGIONS cell."""
    size = np.array(
        [check_size(f"box size {axis}", s, BOX_SIZE_RANGE_M) for axis, s in zip("xyz", size_xyz_m, strict=True)]
    )
    half = size / 2
    centre = np.array([0.0, 0.0, half[2]])
    vertices, normals, uvs, tris = [], [], [], []
    for face, ((n_axis, n_sign), (u_axis, u_sign), (v_axis, v_sign)) in _BOX_FACE_AXES.items():
        normal = np.zeros(3)
        normal[n_axis] = n_sign
        u_dir = np.zeros(3)
        u_dir[u_axis] = u_sign
        v_dir = np.zeros(3)
        v_dir[v_axis] = v_sign
        u0, v0, u1, v1 = BOX_FACE_UV_REGIONS[face]
        base = len(vertices)
        for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            vertices.append(centre + normal * half[n_axis] + su * u_dir * half[u_axis] + sv * v_dir * half[v_axis])
            normals.append(normal)
            uvs.append((u0 if su < 0 else u1, v0 if sv < 0 else v1))
        tris += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    verts = np.array(vertices)
    verts[np.abs(verts) < 1e-15] = 0.0
    return TriangleMesh(verts, np.array(normals), np.array(uvs), np.array(tris, dtype=np.int64))
