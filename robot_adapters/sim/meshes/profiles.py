"""Lathe profiles of round objects: the (radius, height) outline a bottle, cup, mug or vase is revolved from.

Sizes are checked against the ranges of real products; each profile names the height spans of its parts
(label, cap...) so textures can put their bands there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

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
# Drink cans: from 150 ml minis (53 x 89 mm) to 500 ml (66 x 168 mm).
CAN_HEIGHT_RANGE_M: tuple[float, float] = (0.08, 0.18)
CAN_DIAMETER_RANGE_M: tuple[float, float] = (0.05, 0.075)

# Corners rounded by arcs are sampled at about this angular step.
ARC_STEP_DEG = 15.0
# Float noise below this in a profile's heights is not a change of direction.
_HEIGHT_TOLERANCE_M = 1e-12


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


def check_size(what: str, value: float, bounds: tuple[float, float]) -> float:
    """`value` as a float, or a ValueError naming `what` if it is not a finite size within `bounds` (metres)."""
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
    height = check_size("bottle height", height_m, BOTTLE_HEIGHT_RANGE_M)
    diameter = check_size("bottle diameter", diameter_m, BOTTLE_DIAMETER_RANGE_M)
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


def vessel_size(what: str, height_m: float, diameter_m: float) -> tuple[float, float]:
    """Checked (height, diameter) of a cup, mug or vase; `what` names it in the error."""
    height = check_size(f"{what} height", height_m, VESSEL_SIZE_RANGE_M)
    return height, check_size(f"{what} diameter", diameter_m, VESSEL_SIZE_RANGE_M)


def cup_profile(height_m: float = 0.095, diameter_m: float = 0.080) -> LatheProfile:
    """Open tapered cup (coffee or tea cup): narrower base, rounded rim, an inside and a floor."""
    height, diameter = vessel_size("cup", height_m, diameter_m)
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


def can_profile(height_m: float = 0.115, diameter_m: float = 0.066) -> LatheProfile:
    """Closed profile of an aluminium drink can: a domed foot, a straight printed wall, a necked shoulder and
    the lid's rim. Parts: "body" (the wall), "label" (its printed span) and "cap"
    (neck, rim and lid: bare metal)."""
    height = check_size("can height", height_m, CAN_HEIGHT_RANGE_M)
    diameter = check_size("can diameter", diameter_m, CAN_DIAMETER_RANGE_M)
    radius = diameter / 2
    foot_radius = 0.80 * radius  # the stand ring under the dome
    lid_radius = 0.82 * radius  # a 202 lid on a 211 body (54 mm over 66 mm), the common ratio
    z_foot, z_neck = 0.010, height - 0.012
    radii, heights = _round_corners(
        [
            (0.0, 0.0, 0.0),
            (foot_radius, 0.0, 0.002),
            (radius, z_foot, 0.004),
            (radius, z_neck, 0.004),
            (lid_radius, height, 0.001),
            (0.0, height, 0.0),
        ]
    )
    parts = {"body": (z_foot, z_neck), "label": (z_foot + 0.004, z_neck - 0.004), "cap": (z_neck, height)}
    return LatheProfile(tuple(radii), tuple(heights), parts)


def mug_profile(height_m: float = 0.095, diameter_m: float = 0.082) -> LatheProfile:
    """Open straight-walled ceramic mug body (without its handle: see `mug_handle_mesh`)."""
    height, diameter = vessel_size("mug", height_m, diameter_m)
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
    height, diameter = vessel_size("vase", height_m, diameter_m)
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
