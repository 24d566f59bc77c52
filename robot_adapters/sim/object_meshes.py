"""Procedural, deterministic textured meshes of tabletop objects for the simulated room.

The pybullet camera (TinyRenderer and the EGL renderer) renders these at 320x240 and a detector
trained on real photographs (an SSD on OpenImages) must recognise them, so the shapes follow real
products (bottle body, shoulder, neck, cap; cups and mugs with an inside; books and boxes with
printed faces) and the textures carry the cues a detector keys on: labels, caps, highlights.

Conventions: metres, z up, the object's origin at the centre of its base on the table, so every
mesh spans z from 0 to its height. Meshes are written at their final size (never scale them when
loading: pybullet caches a mesh per file name and the EGL renderer ignores a second meshScale), one
file set per distinct object, named from a hash of its content.

Texture images are numpy uint8 arrays of shape (rows, columns, 3); row 0 is the top of the image,
which is texture coordinate v = 1 (the OBJ convention, which both pybullet renderers follow).
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
from PIL import Image

BOTTLE_SHAPES: tuple[str, ...] = ("water", "soda", "flask", "slim")
# Sizes that give the 0.2-0.3 L class of small bottles the robot is asked to fetch.
BOTTLE_DEFAULT_SIZES_M: Mapping[str, tuple[float, float]] = MappingProxyType(
    {"water": (0.168, 0.051), "soda": (0.165, 0.050), "flask": (0.148, 0.058), "slim": (0.200, 0.045)}
)
BOTTLE_HEIGHT_RANGE_M: tuple[float, float] = (0.08, 0.40)
BOTTLE_DIAMETER_RANGE_M: tuple[float, float] = (0.03, 0.12)
CAP_HEIGHT_RANGE_M: tuple[float, float] = (0.015, 0.025)
# A 28 mm PCO neck finish is near universal on small PET bottles; thinner bottles get a thinner neck.
NECK_RADIUS_RANGE_M: tuple[float, float] = (0.0095, 0.0135)
CAP_OVERHANG_RANGE_M: tuple[float, float] = (0.0012, 0.0025)
CAP_BEVEL_M = 0.001

VESSEL_SIZE_RANGE_M: tuple[float, float] = (0.03, 0.40)  # cups, mugs and vases
BOX_SIZE_RANGE_M: tuple[float, float] = (0.001, 20.0)  # from a book cover's thickness to a floor slab

DEFAULT_SEGMENTS = 32
SEGMENTS_RANGE: tuple[int, int] = (8, 256)
# Profile corners sharper than this get split vertices so the edge renders crisp instead of smeared.
CREASE_ANGLE_DEG = 35.0
# Corners rounded by arcs are sampled at about this angular step.
ARC_STEP_DEG = 15.0

# Around the circumference, u = 0 is the +x direction and u grows counter-clockwise seen from
# above; the label's logo is centred at this u, which is the -y direction (towards a camera at -y).
LABEL_FRONT_U = 0.75
BOTTLE_TEXTURE_SIZE_PX: tuple[int, int] = (256, 128)  # rows (v), columns (u)
BOX_TEXTURE_SIZE_PX: tuple[int, int] = (256, 384)  # a 2 x 3 atlas of 128 px cells

# Where each face of a box lands in its texture, as (u0, v0, u1, v1): a 3 x 2 grid, positive faces
# in the top row. Cells are inset by a texel so filtering never bleeds one face into the next.
_BOX_CELL_INSET = 1.0 / 256.0
BOX_FACE_UV_REGIONS: Mapping[str, tuple[float, float, float, float]] = MappingProxyType(
    {
        face: (
            col / 3 + _BOX_CELL_INSET,
            v0 + _BOX_CELL_INSET,
            (col + 1) / 3 - _BOX_CELL_INSET,
            v0 + 0.5 - _BOX_CELL_INSET,
        )
        for faces, v0 in ((("+x", "+y", "+z"), 0.5), (("-x", "-y", "-z"), 0.0))
        for col, face in enumerate(faces)
    }
)

# Bumped whenever the generated geometry or file layout changes, so old cached files are not reused.
MESH_FORMAT_VERSION = 1
# Float noise below this in a profile's heights is not a change of direction.
_HEIGHT_TOLERANCE_M = 1e-12
_NAME_PATTERN = re.compile(r"^[A-Za-z0-9_-]{1,48}$")


# --------------------------------------------------------------------------------------------
# Profiles


@dataclass(frozen=True)
class LatheProfile:
    """A surface of revolution about z, as a polyline (r_i, z_i) in a half-plane.

    It starts at the bottom centre (0, 0), runs up the outside and ends on the axis: at the top for
    a closed object (bottle), or, for an open one (cup, mug, vase), over the rim, down the inside
    and across the inner floor. `parts` maps a part name to the (z_start, z_end) it covers on the
    outside, which is where textures put their bands (see `part_v_ranges`).
    """

    radii_m: tuple[float, ...]
    heights_m: tuple[float, ...]
    parts: Mapping[str, tuple[float, float]] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        radii = tuple(float(r) for r in self.radii_m)
        heights = tuple(float(z) for z in self.heights_m)
        object.__setattr__(self, "radii_m", radii)
        object.__setattr__(self, "heights_m", heights)
        if len(radii) != len(heights):
            raise ValueError(f"LatheProfile: {len(radii)} radii but {len(heights)} heights; they must pair up")
        if len(radii) < 3:
            raise ValueError(f"LatheProfile: needs at least 3 points, got {len(radii)}")
        r = np.array(radii)
        z = np.array(heights)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(z))):
            raise ValueError("LatheProfile: radii and heights must be finite (found NaN or infinity)")
        if np.any(r < 0):
            raise ValueError(f"LatheProfile: radii must be >= 0, found {r.min():.6g} m at index {int(r.argmin())}")
        if np.any(z < 0):
            raise ValueError(f"LatheProfile: heights must be >= 0, found {z.min():.6g} m at index {int(z.argmin())}")
        if r[0] != 0.0 or z[0] != 0.0:
            raise ValueError(
                f"LatheProfile: must start at the bottom centre (0, 0), starts at ({r[0]:.6g}, {z[0]:.6g})"
            )
        if r[-1] != 0.0:
            raise ValueError(f"LatheProfile: must end on the axis (radius 0), ends at radius {r[-1]:.6g} m")
        if np.any(np.hypot(np.diff(r), np.diff(z)) < 1e-9):
            raise ValueError("LatheProfile: two consecutive points coincide (zero-length segment)")
        # The outside climbs until the first fall; from there on the inside must only descend.
        if np.any(np.diff(z[self._outer_end_index(z) :]) > _HEIGHT_TOLERANCE_M):
            raise ValueError(
                "LatheProfile: heights must not decrease up the outside and must not increase down the inside "
                "(the profile goes up once, over the top or rim, and at most down once)"
            )
        frozen: dict[str, tuple[float, float]] = {}
        for name, span in dict(self.parts).items():
            z0, z1 = (float(v) for v in span)
            if not (math.isfinite(z0) and math.isfinite(z1)) or not (0.0 <= z0 <= z1 <= z.max() + 1e-12):
                raise ValueError(
                    f"LatheProfile: part {name!r} spans ({z0}, {z1}), outside 0..{z.max():.6g} m or reversed"
                )
            frozen[str(name)] = (z0, z1)
        object.__setattr__(self, "parts", MappingProxyType(frozen))

    @staticmethod
    def _outer_end_index(z: np.ndarray) -> int:
        """Index of the last point of the non-decreasing run that climbs the outside."""
        falling = np.nonzero(np.diff(z) < -_HEIGHT_TOLERANCE_M)[0]
        return int(falling[0]) if falling.size else len(z) - 1

    @property
    def height_m(self) -> float:
        return max(self.heights_m)

    @property
    def max_radius_m(self) -> float:
        return max(self.radii_m)

    @property
    def is_open(self) -> bool:
        """True for a vessel (cup, mug, vase): the profile comes back down the inside."""
        return self.heights_m[-1] < self.height_m

    def arc_length_v(self) -> np.ndarray:
        """Texture v of each profile point: arc length from the bottom centre, normalised to 0..1.

        Arc length (rather than height) gives the flat base and cap top their own texture rows and
        keeps texel density even over the shoulder.
        """
        r = np.array(self.radii_m)
        z = np.array(self.heights_m)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r), np.diff(z)))])
        return s / s[-1]

    def part_v_ranges(self) -> dict[str, tuple[float, float]]:
        """Each part's (v_start, v_end): where a texture must draw it for the mesh to show it there.

        A part starts where the outside first reaches z_start and ends where it last is at z_end, so
        a horizontal step or disc at a boundary (the cap's underside, the cap's top) belongs to the
        part above or below it respectively.
        """
        z = np.array(self.heights_m)
        v = self.arc_length_v()
        top = self._outer_end_index(z)
        zo, vo = z[: top + 1], v[: top + 1]

        def first_v(target: float) -> float:
            i = int(np.searchsorted(zo, target, side="left"))
            if i == 0:
                return float(vo[0])
            if i >= len(zo):
                return float(vo[-1])
            return float(np.interp(target, zo[i - 1 : i + 1], vo[i - 1 : i + 1]))

        def last_v(target: float) -> float:
            i = int(np.searchsorted(zo, target, side="right"))
            if i >= len(zo):
                return float(v[-1]) if top == len(z) - 1 else float(vo[-1])
            if i == 0:
                return float(vo[0])
            return float(np.interp(target, zo[i - 1 : i + 1], vo[i - 1 : i + 1]))

        return {name: (first_v(z0), last_v(z1)) for name, (z0, z1) in self.parts.items()}


def lathe_volume_m3(profile: LatheProfile) -> float:
    """Volume swept by the region between the profile and the axis.

    For a closed profile that is the volume the surface encloses; for an open vessel it is the
    volume of its walls and floor (the hollow is subtracted by the descending inner wall).
    """
    r = np.array(profile.radii_m)
    z = np.array(profile.heights_m)
    r0, r1 = r[:-1], r[1:]
    # Exact for each conical frustum between consecutive points; the closing edge runs along the axis.
    return float(np.sum(math.pi * np.diff(z) * (r0 * r0 + r0 * r1 + r1 * r1) / 3.0))


def lathe_centroid_z_m(profile: LatheProfile) -> float:
    """Height of the centroid of the volume `lathe_volume_m3` measures (a filled bottle's centre of mass)."""
    r = np.array(profile.radii_m)
    z = np.array(profile.heights_m)
    # pi r^2 z dz is cubic along each straight edge, so two-point Gauss-Legendre integrates it exactly.
    moment = 0.0
    for t in (0.5 - 0.5 / math.sqrt(3.0), 0.5 + 0.5 / math.sqrt(3.0)):
        rt = r[:-1] + (r[1:] - r[:-1]) * t
        zt = z[:-1] + (z[1:] - z[:-1]) * t
        moment += float(np.sum(0.5 * math.pi * rt * rt * zt * np.diff(z)))
    return moment / lathe_volume_m3(profile)


def _check_size(what: str, value: float, bounds: tuple[float, float]) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number of metres, got {value}")
    if value <= 0:
        raise ValueError(f"{what} must be positive, got {value} m")
    if not bounds[0] <= value <= bounds[1]:
        raise ValueError(f"{what} must be within {bounds[0]}..{bounds[1]} m, got {value} m")
    return value


def _round_corners(points: Sequence[tuple[float, float, float]]) -> tuple[list[float], list[float]]:
    """Polyline through (r, z, corner_radius) points, each corner replaced by a tangent arc.

    A corner's radius is shrunk where needed so its arc uses at most half of each adjacent segment,
    which keeps neighbouring arcs from overlapping.
    """
    p = np.array([(r, z) for r, z, _ in points], dtype=float)
    out: list[np.ndarray] = [p[0]]
    for i in range(1, len(p) - 1):
        radius = points[i][2]
        d1, d2 = p[i - 1] - p[i], p[i + 1] - p[i]
        l1, l2 = float(np.hypot(*d1)), float(np.hypot(*d2))
        cos_full = float(np.dot(d1, d2) / (l1 * l2))
        if radius <= 0 or cos_full < -0.9999 or l1 == 0 or l2 == 0:
            out.append(p[i])
            continue
        d1, d2 = d1 / l1, d2 / l2
        half = math.acos(max(-1.0, min(1.0, cos_full))) / 2.0
        tangent = min(radius / math.tan(half), 0.5 * l1, 0.5 * l2)
        radius = tangent * math.tan(half)
        t1, t2 = p[i] + d1 * tangent, p[i] + d2 * tangent
        bisector = (d1 + d2) / np.hypot(*(d1 + d2))
        centre = p[i] + bisector * (radius / math.sin(half))
        a1 = math.atan2(*(t1 - centre)[::-1])
        a2 = math.atan2(*(t2 - centre)[::-1])
        sweep = (a2 - a1 + math.pi) % (2 * math.pi) - math.pi
        steps = max(2, math.ceil(abs(math.degrees(sweep)) / ARC_STEP_DEG))
        out.append(t1)  # the exact tangent points, so arcs meet straight segments without float noise
        for a in np.linspace(a1, a1 + sweep, steps + 1)[1:-1]:
            out.append(centre + radius * np.array([math.cos(a), math.sin(a)]))
        out.append(t2)
    out.append(p[-1])
    pts = np.array(out)
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
    pts = pts[keep]
    # Arcs ending on the axis or the base plane come back with rounding noise; snap it away.
    pts[np.abs(pts) < 1e-12] = 0.0
    return [float(r) for r in pts[:, 0]], [float(z) for z in pts[:, 1]]


@dataclass(frozen=True)
class _BottleStyle:
    shoulder_fraction: float  # shoulder height / bottle height
    neck_fraction: float  # visible neck height / bottle height
    shoulder_curve: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # t -> (radius blend, height blend)
    base_fillet_fraction: float  # base edge radius / body radius
    waist_depth_fraction: float  # radial depth of a grip waist / body radius; 0 for a straight body
    label_fractions: tuple[float, float]  # label span as fractions of the body height


def _dome_shoulder(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Quarter ellipse: leaves the body vertically and meets the neck flat, like a still-water bottle.
    a = t * (math.pi / 2)
    return np.cos(a) ** 0.8, np.sin(a)


def _ogive_shoulder(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Parabola: a long, gently narrowing shoulder like a soft-drink bottle.
    return 1.0 - t * t, t


def _conical_shoulder(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Straight cone with a quadratic blend out of the body, like a glass flask or juice bottle.
    blend = 0.25
    slope = 1.0 / (1.0 - blend / 2)
    f = np.where(t < blend, 1.0 - slope * t * t / (2 * blend), 1.0 - slope * (t - blend / 2))
    return np.clip(f, 0.0, 1.0), t


_BOTTLE_STYLES: Mapping[str, _BottleStyle] = MappingProxyType(
    {
        "water": _BottleStyle(0.17, 0.06, _dome_shoulder, 0.18, 0.0, (0.30, 0.80)),
        "soda": _BottleStyle(0.22, 0.05, _ogive_shoulder, 0.25, 0.07, (0.45, 0.90)),
        "flask": _BottleStyle(0.30, 0.08, _conical_shoulder, 0.12, 0.0, (0.18, 0.84)),
        "slim": _BottleStyle(0.16, 0.07, _ogive_shoulder, 0.14, 0.0, (0.22, 0.82)),
    }
)
_SHOULDER_POINTS = 12
_WAIST_POINTS = 14
_WAIST_SPAN_FRACTIONS = (0.08, 0.45)  # where along the body a soda bottle's grip waist sits


def bottle_profile(shape: str, height_m: float, diameter_m: float) -> LatheProfile:
    """Closed profile of a small bottle: body, shoulder, neck and a cap slightly wider than the neck.

    `diameter_m` is the widest diameter (the body), `height_m` includes the cap. The profile's
    parts are "body", "label" (on the body), "shoulder", "neck" and "cap".
    """
    if shape not in _BOTTLE_STYLES:
        raise ValueError(f"unknown bottle shape {shape!r}; valid shapes: {', '.join(BOTTLE_SHAPES)}")
    height = _check_size("bottle height", height_m, BOTTLE_HEIGHT_RANGE_M)
    diameter = _check_size("bottle diameter", diameter_m, BOTTLE_DIAMETER_RANGE_M)
    if diameter > 0.6 * height:
        raise ValueError(f"bottle diameter {diameter} m is too wide for height {height} m (at most 0.6 x height)")
    style = _BOTTLE_STYLES[shape]
    radius = diameter / 2
    cap_height = float(np.clip(0.1 * height, *CAP_HEIGHT_RANGE_M))
    neck_radius = float(np.clip(0.42 * radius, *NECK_RADIUS_RANGE_M))
    cap_radius = neck_radius + float(np.clip(0.06 * radius, *CAP_OVERHANG_RANGE_M))
    z_cap = height - cap_height
    z_neck = z_cap - style.neck_fraction * height
    z_body = z_neck - style.shoulder_fraction * height

    corners: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0), (radius, 0.0, style.base_fillet_fraction * radius)]
    if style.waist_depth_fraction > 0:
        s0, s1 = _WAIST_SPAN_FRACTIONS
        s = np.linspace(s0, s1, _WAIST_POINTS)
        waist = radius * (1.0 - style.waist_depth_fraction * np.sin(math.pi * (s - s0) / (s1 - s0)) ** 2)
        corners += [(float(r), float(f * z_body), 0.0) for r, f in zip(waist, s, strict=True)]
    t = np.linspace(0.0, 1.0, _SHOULDER_POINTS + 1)
    blend_r, blend_z = style.shoulder_curve(t)
    corners += [
        (neck_radius + (radius - neck_radius) * float(br), z_body + (z_neck - z_body) * float(bz), 0.0)
        for br, bz in zip(blend_r, blend_z, strict=True)
    ]
    corners += [
        (neck_radius, z_cap, 0.0),
        (cap_radius, z_cap, 0.0),
        (cap_radius, height, CAP_BEVEL_M),
        (0.0, height, 0.0),
    ]
    radii, heights = _round_corners(corners)
    label0, label1 = style.label_fractions
    parts = {
        "body": (0.0, z_body),
        "label": (label0 * z_body, label1 * z_body),
        "shoulder": (z_body, z_neck),
        "neck": (z_neck, z_cap),
        "cap": (z_cap, height),
    }
    return LatheProfile(tuple(radii), tuple(heights), parts)


def _vessel_size(what: str, height_m: float, diameter_m: float) -> tuple[float, float]:
    height = _check_size(f"{what} height", height_m, VESSEL_SIZE_RANGE_M)
    return height, _check_size(f"{what} diameter", diameter_m, VESSEL_SIZE_RANGE_M)


def cup_profile(height_m: float = 0.095, diameter_m: float = 0.080) -> LatheProfile:
    """Open tapered cup (coffee or tea cup): narrower base, rounded rim, an inside and a floor."""
    height, diameter = _vessel_size("cup", height_m, diameter_m)
    radius = diameter / 2
    base_radius = 0.68 * radius
    wall = float(np.clip(0.035 * diameter, 0.0025, 0.005))
    floor = 2.0 * wall
    # The inner wall runs parallel to the tapered outer wall.
    taper = (radius - base_radius) / height
    inner_base = base_radius - wall + taper * floor
    radii, heights = _round_corners(
        [
            (0.0, 0.0, 0.0),
            (base_radius, 0.0, 0.08 * radius),
            (radius, height, wall / 2),
            (radius - wall, height, wall / 2),
            (inner_base, floor, 0.12 * radius),
            (0.0, floor, 0.0),
        ]
    )
    # The tapered wall meets the rim arc just inside the asked radius; pin the rim to it.
    scale = radius / max(radii)
    return LatheProfile(tuple(r * scale for r in radii), tuple(heights), {"body": (0.0, height)})


def mug_profile(height_m: float = 0.095, diameter_m: float = 0.082) -> LatheProfile:
    """Open straight-walled ceramic mug body (without its handle: see `mug_handle_mesh`)."""
    height, diameter = _vessel_size("mug", height_m, diameter_m)
    radius = diameter / 2
    wall = float(np.clip(0.06 * diameter, 0.004, 0.007))
    floor = 1.6 * wall
    radii, heights = _round_corners(
        [
            (0.0, 0.0, 0.0),
            (radius, 0.0, 0.1 * radius),
            (radius, height, wall / 2),
            (radius - wall, height, wall / 2),
            (radius - wall, floor, 0.15 * radius),
            (0.0, floor, 0.0),
        ]
    )
    return LatheProfile(tuple(radii), tuple(heights), {"body": (0.0, height)})


# Vase outline as (radius / max radius, height / height) control points of a smooth spline:
# a foot, a round belly, a narrow neck and a flared lip.
_VASE_OUTLINE = np.array(
    [
        (0.50, 0.00),
        (0.58, 0.04),
        (0.86, 0.17),
        (1.00, 0.36),
        (0.88, 0.56),
        (0.55, 0.74),
        (0.40, 0.85),
        (0.42, 0.94),
        (0.52, 1.00),
    ]
)
_VASE_SAMPLES_PER_SPAN = 5
_VASE_INNER_DEPTH_FRACTION = 0.3  # how far down the neck the modelled inside goes


def _catmull_rom(points: np.ndarray, samples_per_span: int) -> np.ndarray:
    """Uniform Catmull-Rom spline through `points` (end tangents mirrored)."""
    padded = np.vstack([2 * points[0] - points[1], points, 2 * points[-1] - points[-2]])
    t = np.linspace(0.0, 1.0, samples_per_span, endpoint=False)[:, None]
    out = []
    for i in range(1, len(padded) - 2):
        p0, p1, p2, p3 = padded[i - 1 : i + 3]
        out.append(
            0.5 * (2 * p1 + (p2 - p0) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2 + (3 * p1 - p0 - 3 * p2 + p3) * t**3)
        )
    out.append(points[-1:])
    return np.vstack(out)


def vase_profile(height_m: float = 0.22, diameter_m: float = 0.13) -> LatheProfile:
    """Open vase: foot, round belly, narrow neck and flared lip, with the inside modelled down the neck."""
    height, diameter = _vessel_size("vase", height_m, diameter_m)
    radius = diameter / 2
    outline = _catmull_rom(_VASE_OUTLINE, _VASE_SAMPLES_PER_SPAN)
    outline[:, 0] /= outline[:, 0].max()  # the spline overshoots the belly slightly; pin it to the asked size
    r_out = outline[:, 0] * radius
    z_out = outline[:, 1] * height
    wall = float(np.clip(0.03 * diameter, 0.003, 0.006))
    z_floor = (1.0 - _VASE_INNER_DEPTH_FRACTION) * height
    inside = z_out >= z_floor
    z_in = np.concatenate([z_out[inside][::-1][1:], [z_floor]])
    r_in = np.interp(z_in, z_out, r_out) - wall
    corners = [(0.0, 0.0, 0.0)]
    corners += [
        (float(r), float(z), 0.004 if i == 0 else 0.0) for i, (r, z) in enumerate(zip(r_out, z_out, strict=True))
    ]
    corners[-1] = (corners[-1][0], corners[-1][1], wall / 2)
    corners += [(float(r_out[-1] - wall), height, wall / 2)]
    corners += [(float(r), float(z), 0.0) for r, z in zip(r_in, z_in, strict=True)]
    corners += [(0.0, z_floor, 0.0)]
    radii, heights = _round_corners(corners)
    return LatheProfile(tuple(radii), tuple(heights), {"body": (0.0, height)})


# --------------------------------------------------------------------------------------------
# Meshes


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
    height, diameter = _vessel_size("mug", height_m, diameter_m)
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
        [_check_size(f"box size {axis}", s, BOX_SIZE_RANGE_M) for axis, s in zip("xyz", size_xyz_m, strict=True)]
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


# --------------------------------------------------------------------------------------------
# Textures


def _rgb_checked(what: str, rgb: Sequence[int]) -> np.ndarray:
    values = tuple(rgb)
    if len(values) != 3 or not all(isinstance(c, (int, np.integer)) and 0 <= c <= 255 for c in values):
        raise ValueError(f"{what} must be three integers 0..255, got {rgb!r}")
    return np.array(values, dtype=np.float32)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """Value noise in [-1, 1]: a coarse random grid, bilinearly upsampled (wraps in columns)."""
    rows, cols = shape
    coarse = rng.uniform(-1.0, 1.0, (cells[0] + 1, cells[1] + 1)).astype(np.float32)
    coarse[:, -1] = coarse[:, 0]
    y = np.linspace(0, cells[0], rows, dtype=np.float32)
    x = np.linspace(0, cells[1], cols, endpoint=False, dtype=np.float32)
    y0 = np.minimum(y.astype(int), cells[0] - 1)
    x0 = np.minimum(x.astype(int), cells[1] - 1)
    fy, fx = (y - y0)[:, None], (x - x0)[None, :]
    top = coarse[y0][:, x0] * (1 - fx) + coarse[y0][:, x0 + 1] * fx
    bottom = coarse[y0 + 1][:, x0] * (1 - fx) + coarse[y0 + 1][:, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _luminance(rgb: np.ndarray) -> float:
    return float(0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2])


def _contrast_rgb(rgb: np.ndarray) -> np.ndarray:
    """A colour that reads clearly on `rgb`: off-white on dark or saturated colours, dark otherwise."""
    return np.array([246.0, 244.0, 236.0], np.float32) if _luminance(rgb) < 150 else rgb * 0.28


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _v_rows(v0: float, v1: float, rows: int) -> slice:
    """Image rows that show texture coordinates v0..v1 (row 0 is v = 1)."""
    return slice(int(round((1.0 - v1) * rows)), max(int(round((1.0 - v0) * rows)), int(round((1.0 - v1) * rows)) + 1))


def _u_distance(u: np.ndarray, centre: float) -> np.ndarray:
    """Distance around the circumference, in u, wrapping at the seam."""
    d = np.abs(u - centre) % 1.0
    return np.minimum(d, 1.0 - d)


def _text_rows(
    image: np.ndarray,
    rng: np.random.Generator,
    rows: slice,
    cols: slice,
    colour: np.ndarray,
    line_px: int = 2,
    gap_px: int = 3,
    wrap: bool = True,
) -> None:
    """Rows of small rectangles of random widths, which read as printed text at a distance."""
    width = image.shape[1]
    col_start = cols.start
    col_stop = cols.stop
    for top in range(rows.start, rows.stop - line_px + 1, line_px + gap_px):
        x = col_start + int(rng.integers(0, 3))
        line_end = col_stop - int(rng.integers(0, max(1, (col_stop - col_start) // 4)))
        while x < line_end:
            word = int(rng.integers(2, 8))
            end = min(x + word, line_end)
            idx = np.arange(x, end)
            image[top : top + line_px, idx % width if wrap else idx] = colour
            x = end + int(rng.integers(1, 3))


DEFAULT_BOTTLE_PART_V: Mapping[str, tuple[float, float]] = MappingProxyType(
    bottle_profile("water", *BOTTLE_DEFAULT_SIZES_M["water"]).part_v_ranges()
)


def bottle_texture(
    body_rgb: Sequence[int],
    label_rgb: Sequence[int],
    cap_rgb: Sequence[int],
    seed: int,
    part_v: Mapping[str, tuple[float, float]] | None = None,
    size_px: tuple[int, int] = BOTTLE_TEXTURE_SIZE_PX,
) -> np.ndarray:
    """Bottle texture: plastic/glass body with a highlight stripe, a printed paper label, a ridged cap.

    `part_v` gives each part's v range; pass `profile.part_v_ranges()` of the bottle it is for (the
    default fits the default water bottle). u runs around the bottle, the logo faces LABEL_FRONT_U.
    """
    body = _rgb_checked("body_rgb", body_rgb)
    label = _rgb_checked("label_rgb", label_rgb)
    cap = _rgb_checked("cap_rgb", cap_rgb)
    layout = dict(DEFAULT_BOTTLE_PART_V if part_v is None else part_v)
    missing = {"body", "label", "cap"} - layout.keys()
    if missing:
        raise ValueError(f"part_v lacks the parts {sorted(missing)}")
    rows, cols = size_px
    rng = np.random.default_rng(seed)
    u = (np.arange(cols, dtype=np.float32) + 0.5) / cols

    image = np.empty((rows, cols, 3), np.float32)
    image[:] = body * (1.0 + 0.025 * _smooth_noise(rng, (rows, cols), (8, 8)))[..., None]
    # A window's reflection: a bright stripe just off the front plus a faint one beside it. Baked in:
    # real bottles show this streak under any room light, and neither renderer draws reflections.
    highlight = 0.65 * np.exp(-0.5 * (_u_distance(u, LABEL_FRONT_U - 0.08) / 0.018) ** 2)
    highlight += 0.30 * np.exp(-0.5 * (_u_distance(u, LABEL_FRONT_U + 0.06) / 0.010) ** 2)
    image += (255.0 - image) * highlight[None, :, None]

    # Label: label colour, stripes near its edges, a logo block at the front, small text at the back.
    label_rows = _v_rows(*layout["label"], rows)
    lr0, lr1 = label_rows.start, label_rows.stop
    height = lr1 - lr0
    ink = _contrast_rgb(label)
    # A shade between label and ink, never a new hue: the label must keep reading as one colour.
    accent = 0.55 * label + 0.45 * ink
    image[label_rows] = label * (1.0 + 0.02 * _smooth_noise(rng, (height, cols), (4, 6)))[..., None]
    stripe = max(1, round(0.06 * height))
    for frac in (0.10, 0.84):
        top = lr0 + round(frac * height)
        image[top : top + stripe] = accent
    y = (np.arange(height, dtype=np.float32) + 0.5) / height
    du = _u_distance(u, LABEL_FRONT_U)
    badge_half_u = 0.085 + 0.02 * float(rng.random())
    badge = ((du[None, :] / badge_half_u) ** 2 + ((y[:, None] - 0.5) / 0.30) ** 2) <= 1.0
    if rng.random() < 0.5:  # some brands use a panel rather than an oval badge
        badge = (du[None, :] <= badge_half_u) & (np.abs(y[:, None] - 0.5) <= 0.26)
    image[lr0:lr1][badge] = ink
    word_rows = slice(lr0 + round(0.44 * height), lr0 + round(0.56 * height) + 1)
    word_cols = np.nonzero(du <= 0.65 * badge_half_u)[0]
    image[word_rows, word_cols] = label
    small_rows = slice(lr0 + round(0.33 * height), lr0 + round(0.38 * height) + 1)
    image[small_rows, np.nonzero(du <= 0.4 * badge_half_u)[0]] = accent
    back = (LABEL_FRONT_U + 0.30) % 1.0
    text_ink = np.array([38.0, 38.0, 44.0], np.float32) if _luminance(label) > 110 else ink
    _text_rows(
        image,
        rng,
        slice(lr0 + round(0.24 * height), lr0 + round(0.80 * height)),
        slice(round(back * cols), round(back * cols) + round(0.34 * cols)),
        text_ink,
    )
    # The label is glossy paper: it keeps a fainter copy of the highlight.
    image[label_rows] += (255.0 - image[label_rows]) * (0.35 * highlight)[None, :, None]

    # Cap: fine vertical ridges (knurling) and a darker tamper ring at its lower edge.
    cap_rows = _v_rows(*layout["cap"], rows)
    ridges = 1.0 - 0.16 * (0.5 + 0.5 * np.cos(2 * math.pi * 40 * u))
    image[cap_rows] = cap[None, None, :] * ridges[None, :, None]
    ring = max(1, round(0.12 * (cap_rows.stop - cap_rows.start)))
    image[cap_rows.stop - ring : cap_rows.stop] *= 0.8
    return _to_uint8(image)


def plain_texture(rgb: Sequence[int], seed: int, size_px: tuple[int, int] = (64, 64)) -> np.ndarray:
    """A single colour with subtle low-frequency noise, so flat surfaces do not look synthetic."""
    colour = _rgb_checked("rgb", rgb)
    rng = np.random.default_rng(seed)
    shade = 1.0 + 0.03 * _smooth_noise(rng, size_px, (4, 4)) + 0.006 * rng.standard_normal(size_px, dtype=np.float32)
    return _to_uint8(colour * shade[..., None])


def wood_texture(seed: int, rgb: Sequence[int] | None = None, size_px: tuple[int, int] = (256, 256)) -> np.ndarray:
    """Table-top wood: planks along u with wavy grain and dark seams; `rgb` tints it (default oak)."""
    rng = np.random.default_rng(seed)
    rows, cols = size_px
    light = _rgb_checked("rgb", rgb) if rgb is not None else np.array([184.0, 134.0, 86.0], np.float32)
    dark = light * np.array([0.70, 0.63, 0.58], np.float32)
    y = np.arange(rows, dtype=np.float32)[:, None] / rows
    warp = 0.025 * _smooth_noise(rng, size_px, (3, 5)) + 0.006 * _smooth_noise(rng, size_px, (12, 24))
    grain = 0.5 + 0.5 * np.sin(2 * math.pi * 38 * (y + warp))
    grain = grain**3  # narrow dark late-wood lines on lighter early wood
    planks = 4
    plank = np.minimum((y * planks).astype(int), planks - 1)
    tone = rng.uniform(-0.07, 0.07, planks).astype(np.float32)[plank]
    mix = np.clip(0.25 + 0.6 * grain + tone, 0.0, 1.0)
    image = light * (1 - mix[..., None]) + dark * mix[..., None]
    image *= (1.0 + 0.04 * rng.standard_normal((rows, cols), dtype=np.float32))[..., None]
    seam = (np.abs((y * planks) - np.rint(y * planks)) * rows / planks < 0.8)[:, 0]
    image[seam] *= 0.55
    return _to_uint8(image)


def floor_texture(seed: int, rgb: Sequence[int] = (176, 170, 158), tiles: int = 8) -> np.ndarray:
    """Atlas for `write_box_obj` of a floor slab: square tiles with grout lines on its top face."""
    colour = _rgb_checked("rgb", rgb)
    rng = np.random.default_rng(seed)
    rows, cols = BOX_TEXTURE_SIZE_PX
    image = colour * (1.0 + 0.03 * _smooth_noise(rng, (rows, cols), (16, 24)))[..., None]
    top = _cell("+z", image.shape)
    h, w = top[0].stop - top[0].start, top[1].stop - top[1].start
    tone = 1.0 + rng.uniform(-0.04, 0.04, (tiles, tiles)).astype(np.float32)
    ty = np.minimum(np.arange(h) * tiles // h, tiles - 1)
    tx = np.minimum(np.arange(w) * tiles // w, tiles - 1)
    image[top] *= tone[ty][:, tx][..., None]
    grout_rows = (np.arange(h) * tiles) % h < tiles
    grout_cols = (np.arange(w) * tiles) % w < tiles
    cell = image[top]
    cell[grout_rows] *= 0.75
    cell[:, grout_cols] *= 0.75
    return _to_uint8(image)


def _cell(face: str, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """Image rows and columns of a box face's atlas cell (without the inset)."""
    rows, cols = shape[:2]
    u0, v0, u1, v1 = BOX_FACE_UV_REGIONS[face]
    c0 = int(round((u0 - _BOX_CELL_INSET) * cols))
    c1 = int(round((u1 + _BOX_CELL_INSET) * cols))
    return _v_rows(v0 - _BOX_CELL_INSET, v1 + _BOX_CELL_INSET, rows), slice(c0, c1)


def _sub(cell: tuple[slice, slice], x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
    """Part of a cell, in fractions of it: x from its left, y from its bottom (as the viewer sees it)."""
    rs, cs = cell
    h, w = rs.stop - rs.start, cs.stop - cs.start
    return (
        slice(
            rs.start + int(round((1 - y1) * h)), rs.start + max(int(round((1 - y0) * h)), int(round((1 - y1) * h)) + 1)
        ),
        slice(cs.start + int(round(x0 * w)), cs.start + max(int(round(x1 * w)), int(round(x0 * w)) + 1)),
    )


def book_texture(cover_rgb: Sequence[int], seed: int, size_px: tuple[int, int] = BOX_TEXTURE_SIZE_PX) -> np.ndarray:
    """Atlas for `write_box_obj` of a book lying flat: size (width x, length y, thickness z).

    Front cover on +z (title block, artwork, author line), back cover on -z (blurb, barcode), spine
    on -x (title along it), page edges on +x, +y and -y.
    """
    cover = _rgb_checked("cover_rgb", cover_rgb)
    rng = np.random.default_rng(seed)
    rows, cols = size_px
    image = np.empty((rows, cols, 3), np.float32)
    image[:] = cover * (1.0 + 0.03 * _smooth_noise(rng, size_px, (6, 9)))[..., None]
    ink = _contrast_rgb(cover)
    accent = np.array(rng.permutation(cover), dtype=np.float32) * 0.6 + ink * 0.4
    dark = np.array([30.0, 30.0, 34.0], np.float32)

    front = _cell("+z", image.shape)
    image[_sub(front, 0.12, 0.62, 0.88, 0.86)] = ink  # title block
    for y0, y1 in ((0.76, 0.81), (0.67, 0.72)):
        image[_sub(front, 0.2, y0, 0.8 if y0 > 0.7 else 0.64, y1)] = cover * 0.5 if _luminance(ink) > 150 else cover
    art = _sub(front, 0.25, 0.22, 0.75, 0.55)
    h, w = art[0].stop - art[0].start, art[1].stop - art[1].start
    yy, xx = np.mgrid[0:h, 0:w]
    disc = ((yy - h / 2) / (h / 2)) ** 2 + ((xx - w / 2) / (w / 2)) ** 2 <= 1.0
    image[art][disc] = accent
    image[_sub(front, 0.3, 0.08, 0.7, 0.13)] = ink  # author line

    back = _cell("-z", image.shape)
    panel = _sub(back, 0.1, 0.35, 0.9, 0.9)
    image[panel] = cover * 0.85 + ink * 0.15
    _text_rows(image, rng, panel[0], slice(panel[1].start + 4, panel[1].stop - 4), ink, wrap=False)
    barcode = _sub(back, 0.55, 0.06, 0.9, 0.24)
    image[barcode] = (250.0, 250.0, 250.0)
    bar_cols = np.arange(barcode[1].start + 2, barcode[1].stop - 2)
    bars = bar_cols[rng.random(bar_cols.size) < 0.45]
    image[barcode[0].start + 2 : barcode[0].stop - 3, bars] = dark

    spine = _cell("-x", image.shape)
    image[spine] = cover * 0.85
    image[_sub(spine, 0.04, 0.0, 0.07, 1.0)] = accent
    image[_sub(spine, 0.93, 0.0, 0.96, 1.0)] = accent
    image[_sub(spine, 0.2, 0.3, 0.7, 0.7)] = ink  # title along the spine
    image[_sub(spine, 0.78, 0.25, 0.88, 0.75)] = accent  # publisher mark

    paper = np.array([236.0, 230.0, 212.0], np.float32)
    for face in ("+x", "+y", "-y"):
        cell = _cell(face, image.shape)
        block = _sub(cell, 0.0, 0.1, 1.0, 0.9)  # between the boards
        h = block[0].stop - block[0].start
        lines = 1.0 - 0.08 * (rng.random(h) < 0.3)
        image[block] = paper[None, None, :] * lines[:, None, None]
    return _to_uint8(image)


def box_texture(
    rgb: Sequence[int] = (186, 146, 98),
    seed: int = 0,
    print_rgb: Sequence[int] | None = None,
    size_px: tuple[int, int] = BOX_TEXTURE_SIZE_PX,
) -> np.ndarray:
    """Atlas for `write_box_obj` of a cardboard box of colour `rgb`.

    Printed panels (logo and text) on the four sides, packing tape over the flap seam on top and
    bottom. The print colour defaults to one of a few dark inks picked by `seed`.
    """
    board = _rgb_checked("rgb", rgb)
    rng = np.random.default_rng(seed)
    inks = ((28, 58, 140), (150, 28, 30), (22, 96, 52), (34, 34, 36))
    ink = _rgb_checked("print_rgb", print_rgb if print_rgb is not None else inks[int(rng.integers(len(inks)))])
    rows, cols = size_px
    # Corrugated board: blotchy tone plus faint fibre streaks.
    fibres = 0.035 * _smooth_noise(rng, size_px, (40, 3))
    tone = (
        1.0
        + 0.04 * _smooth_noise(rng, size_px, (5, 8))
        + fibres
        + 0.02 * rng.standard_normal(size_px, dtype=np.float32)
    )
    image = board * tone[..., None]
    white = np.array([238.0, 236.0, 228.0], np.float32)
    for face in ("+x", "-x", "+y", "-y"):
        cell = _cell(face, image.shape)
        panel = _sub(cell, 0.12, 0.18, 0.88, 0.82)
        image[panel] = white
        image[_sub(cell, 0.18, 0.55, 0.5, 0.76)] = ink  # logo block
        _text_rows(image, rng, *_sub(cell, 0.55, 0.58, 0.84, 0.76), ink, wrap=False)  # beside the logo
        _text_rows(image, rng, *_sub(cell, 0.18, 0.24, 0.82, 0.48), ink * 0.6, wrap=False)  # product details
        image[_sub(cell, 0.0, 0.0, 1.0, 0.05)] *= 0.85  # edge where the flaps fold
    tape = board * 0.55 + np.array([214.0, 190.0, 140.0], np.float32) * 0.45 + 18.0
    for face in ("+z", "-z"):
        cell = _cell(face, image.shape)
        image[_sub(cell, 0.40, 0.0, 0.60, 1.0)] = tape
        image[_sub(cell, 0.495, 0.0, 0.505, 1.0)] *= 0.7  # the gap between the flaps shows through
    return _to_uint8(image)


# --------------------------------------------------------------------------------------------
# Writers


def _format_rows(prefix: str, values: np.ndarray, decimals: int) -> str:
    if values.size == 0:
        return ""
    rounded = np.round(values, decimals) + 0.0  # + 0.0 turns -0.0 into 0.0 so the text is canonical
    row = prefix + " ".join([f"%.{decimals}f"] * values.shape[1]) + "\n"
    return (row * len(values)) % tuple(rounded.ravel())


def _obj_geometry(parts: Sequence[tuple[str, TriangleMesh]], material: str) -> str:
    chunks: list[str] = []
    offset = 1  # OBJ indices are 1-based and shared by v, vt and vn here
    for part_name, mesh in parts:
        if not _NAME_PATTERN.match(part_name):
            raise ValueError(f"part name {part_name!r} must be 1-48 letters, digits, '_' or '-'")
        uv = mesh.uvs
        if uv.size and (uv.min() < 0.0 or uv.max() > 1.0):
            raise ValueError(f"part {part_name!r} has texture coordinates outside [0, 1]")
        idx = mesh.triangles + offset
        faces = np.repeat(idx, 3, axis=1)
        chunks += [
            f"o {part_name}\n",
            _format_rows("v ", mesh.vertices_m, 6),
            _format_rows("vt ", mesh.uvs, 6),
            _format_rows("vn ", mesh.normals, 5),
            f"usemtl {material}\ns off\n",
            ("f %d/%d/%d %d/%d/%d %d/%d/%d\n" * len(faces)) % tuple(faces.ravel()),
        ]
        offset += len(mesh.vertices_m)
    return "".join(chunks)


def _write_atomic(path: Path, data: bytes) -> None:
    # Another process may be loading the same content-addressed file: never let it see half a file.
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _png_bytes(texture: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    Image.fromarray(texture, "RGB").save(buffer, format="PNG", compress_level=6)
    return buffer.getvalue()


_MATERIAL_TEXT = "Ka 0.000 0.000 0.000\nKd 1.000 1.000 1.000\nKs 0.200 0.200 0.200\nNs 60\nd 1\nillum 2\n"


def write_mesh_obj(
    directory: Path,
    name: str,
    parts: Sequence[tuple[str, TriangleMesh]],
    texture: np.ndarray,
) -> Path:
    """Write `<name>-<hash>.obj/.mtl/.png` into `directory` and return the .obj path.

    The hash covers the geometry, the texture and the material, so identical objects share one
    file set and different ones never collide (pybullet caches meshes by file name). Each part is
    its own OBJ object, which pybullet turns into its own convex hull for collisions.
    """
    if not _NAME_PATTERN.match(name):
        raise ValueError(f"name {name!r} must be 1-48 letters, digits, '_' or '-'")
    texture = np.asarray(texture)
    if texture.dtype != np.uint8 or texture.ndim != 3 or texture.shape[2] != 3:
        raise ValueError(
            f"texture must be a uint8 array of shape (rows, columns, 3), got {texture.dtype} {texture.shape}"
        )
    material = "surface"
    geometry = _obj_geometry(parts, material)
    # Kd stays white so no viewer tints the texture. pybullet's renderers ignore Ks (their gloss comes
    # from getCameraImage's lightSpecularCoeff), so it is only a mild default for other viewers.
    material_text = _MATERIAL_TEXT
    digest = hashlib.sha256()
    for chunk in (str(MESH_FORMAT_VERSION), name, geometry, material_text, repr(texture.shape)):
        digest.update(chunk.encode())
        digest.update(b"\0")
    digest.update(texture.tobytes())
    stem = f"{name}-{digest.hexdigest()[:12]}"
    directory = Path(directory)
    obj_path = directory / f"{stem}.obj"
    if obj_path.exists():  # written last, so its presence means the whole set is there
        return obj_path
    directory.mkdir(parents=True, exist_ok=True)
    _write_atomic(directory / f"{stem}.png", _png_bytes(texture))
    # map_Kd by bare file name: pybullet resolves it next to the .obj, and the set stays relocatable.
    _write_atomic(directory / f"{stem}.mtl", f"newmtl {material}\n{material_text}map_Kd {stem}.png\n".encode())
    header = f"# {name}: generated by robot_adapters.sim.object_meshes (format {MESH_FORMAT_VERSION}), metres, z up\n"
    _write_atomic(obj_path, (header + f"mtllib {stem}.mtl\n" + geometry).encode())
    return obj_path


def write_lathe_obj(
    directory: Path,
    name: str,
    profile: LatheProfile,
    texture: np.ndarray,
    segments: int = DEFAULT_SEGMENTS,
    extra_parts: Sequence[tuple[str, TriangleMesh]] = (),
) -> Path:
    """Revolve `profile` and write it (plus any extra parts, e.g. a mug handle) with `texture`."""
    return write_mesh_obj(directory, name, [("body", lathe_mesh(profile, segments)), *extra_parts], texture)


def write_box_obj(directory: Path, name: str, size_xyz_m: Sequence[float], texture: np.ndarray) -> Path:
    """Write a box (origin at the centre of its bottom face) textured from a BOX_FACE_UV_REGIONS atlas."""
    return write_mesh_obj(directory, name, [("box", box_mesh(size_xyz_m))], texture)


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


DISTRACTOR_KINDS: tuple[str, ...] = ("cup", "mug", "vase", "box", "book")
# Footprints of the box-shaped distractors from (height, width): width is the longest side.
BOX_DEPTH_PER_WIDTH = 0.75
BOOK_DEPTH_PER_WIDTH = 0.7  # a book lies flat, its length along y, cover facing up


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


# --------------------------------------------------------------------------------------------
# Loading into pybullet


def load_textured_body(
    client_id: int,
    obj_path: Path | str,
    mass_kg: float,
    position: Sequence[float],
    orientation_xyzw: Sequence[float] = (0.0, 0.0, 0.0, 1.0),
    com_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
) -> int:
    """Create a pybullet body from a file set written here, with its texture showing.

    The .mtl's map_Kd is all both TinyRenderer and the EGL renderer need, so no loadTexture call is
    made (that would load one more copy of the image per body). Missing texture files would render
    silently white, so they are checked. Collisions use one convex hull per OBJ part.
    `position` places the object's origin (its base centre). `com_offset_m` puts the centre of mass
    where it really is (e.g. `write_bottle`'s height), so tall objects tip like real ones; pybullet
    then reports the centre of mass, not the origin, from getBasePositionAndOrientation.
    """
    from backend.util.quiet_import import import_quietly

    pybullet = import_quietly("pybullet")
    path = Path(obj_path).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"mesh file {path} does not exist")
    for line in path.read_text().splitlines():
        if line.startswith("mtllib "):
            mtl = path.parent / line.split(maxsplit=1)[1].strip()
            if not mtl.is_file():
                raise FileNotFoundError(f"{path.name} names material file {mtl.name}, which does not exist")
            for mline in mtl.read_text().splitlines():
                if mline.startswith("map_Kd "):
                    image = path.parent / mline.split(maxsplit=1)[1].strip()
                    if not image.is_file():
                        raise FileNotFoundError(f"{mtl.name} names texture {image.name}, which does not exist")
    if not (math.isfinite(mass_kg) and mass_kg >= 0):
        raise ValueError(f"mass_kg must be >= 0 (0 makes a static body), got {mass_kg}")
    visual = pybullet.createVisualShape(pybullet.GEOM_MESH, fileName=str(path), physicsClientId=client_id)
    collision = pybullet.createCollisionShape(pybullet.GEOM_MESH, fileName=str(path), physicsClientId=client_id)
    if visual < 0 or collision < 0:
        raise RuntimeError(f"pybullet could not load {path}")
    return pybullet.createMultiBody(
        baseMass=mass_kg,
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=visual,
        basePosition=list(position),
        baseOrientation=list(orientation_xyzw),
        baseInertialFramePosition=[float(c) for c in com_offset_m],
        physicsClientId=client_id,
    )


# --------------------------------------------------------------------------------------------
# Preview: python -m robot_adapters.sim.object_meshes [--egl] [output.png]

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

    from PIL import ImageDraw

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

    def shoot(eye: Sequence[float], target: Sequence[float], vfov_deg: float, label: str) -> Image.Image:
        view = pybullet.computeViewMatrix(eye, target, (0, 0, 1))
        projection = pybullet.computeProjectionMatrixFOV(vfov_deg, width / height, 0.02, 10.0)
        rgba = pybullet.getCameraImage(width, height, view, projection, renderer=renderer, **_PREVIEW_LIGHT)[2]
        image = Image.fromarray(np.asarray(rgba, np.uint8).reshape(height, width, 4)[:, :, :3])
        ImageDraw.Draw(image).text((6, 4), label, fill=(0, 0, 0))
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
        rows: list[Image.Image] = []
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
        tiles: list[Image.Image] = []
        for i, item in enumerate(items):
            x = i * _PREVIEW_TILE_SPACING_M
            body = place(item, x, 0.0)
            lower, upper = pybullet.getAABB(body, physicsClientId=client)
            eye = (x, -_PREVIEW_TILE_DISTANCE_M, table_z + _PREVIEW_CAMERA_RISE_M)
            tiles.append(shoot(eye, (x, 0.0, (lower[2] + upper[2]) / 2), _PREVIEW_CAMERA_VFOV_DEG, item.label))
    pybullet.disconnect(client)

    columns = 4
    zoomed = [row.resize((2 * width, 2 * height), Image.NEAREST) for row in rows]  # pixels as the detector gets them
    sheet = Image.new("RGB", (columns * width, 2 * height + -(-len(tiles) // columns) * height), (255, 255, 255))
    for i, row in enumerate(zoomed):
        sheet.paste(row, (i * 2 * width, 0))
    for i, tile in enumerate(tiles):
        sheet.paste(tile, ((i % columns) * width, 2 * height + (i // columns) * height))
    sheet.save(output)


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="Render every generated object at the robot camera's resolution.")
    parser.add_argument("output", nargs="?", type=Path, default=_PREVIEW_PATH)
    parser.add_argument("--egl", action="store_true", help="use pybullet's EGL renderer instead of TinyRenderer")
    arguments = parser.parse_args()
    _preview(arguments.output, arguments.egl)
    print(arguments.output)
