"""Scenario specs (JSON) and the seeded worlds they generate (`world_spec.py` holds what a world is).

A spec gives ranges; `generate_world(spec, trial)` draws one concrete world
from them with a generator seeded by (spec.seed, trial), so the same spec and
seed always give the same worlds. Impossible ranges are refused with a message
naming the field.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from backend.errors import ScenarioError
from backend.pepper import CAMERAS

# The world's parts (robot_adapters/sim/world_spec.py) are imported from here as well.
from robot_adapters.sim.spec_base import _choice, _range, _Ranges, _Spec, _uniform
from robot_adapters.sim.target_kinds import TARGET_KINDS as TARGET_KINDS
from robot_adapters.sim.target_kinds import CanSpec as CanSpec
from robot_adapters.sim.target_kinds import PaperCupSpec as PaperCupSpec
from robot_adapters.sim.target_kinds import TargetSpec as TargetSpec
from robot_adapters.sim.target_kinds import carton_look, facing_yaw, target_of_kind
from robot_adapters.sim.world_spec import NOMINAL_CAMERAS as NOMINAL_CAMERAS
from robot_adapters.sim.world_spec import Furniture as Furniture
from robot_adapters.sim.world_spec import Lighting as Lighting
from robot_adapters.sim.world_spec import Placed as Placed
from robot_adapters.sim.world_spec import Rgb as Rgb
from robot_adapters.sim.world_spec import TableWorld as TableWorld
from robot_adapters.sim.world_spec import TrueCamera as TrueCamera
from robot_adapters.sim.world_spec import WorldSpec as WorldSpec

DEFAULT_SCENARIO_PATH = Path(__file__).with_name("scenarios") / "default.json"
BOTTLE_MAX_MASS_KG = 0.2
DISTRACTOR_KINDS = ("cup", "mug", "vase", "box", "book")
DISTRACTOR_MASS_KG = {"cup": 0.25, "mug": 0.35, "vase": 0.6, "box": 0.3, "book": 0.5}
BOTTLE_SHAPE_NAMES = ("water", "soda", "flask", "slim")
# Generic (WHO INN) names of common tablets, printed on the simulated medicine cartons.
DRUG_NAMES = (
    "Ibuprofen", "Paracetamol", "Aspirin", "Amoxicillin", "Omeprazole", "Metformin", "Atorvastatin", "Simvastatin",
    "Lisinopril", "Amlodipine", "Cetirizine", "Loratadine", "Diclofenac", "Naproxen", "Ramipril", "Bisoprolol",
    "Levothyroxine", "Furosemide", "Pantoprazole", "Sertraline", "Citalopram", "Tramadol", "Prednisolone",
    "Montelukast", "Losartan", "Metoprolol", "Allopurinol", "Clopidogrel",
)  # fmt: skip
PRINT_FONT_NAMES = ("sans", "sans-bold", "serif", "serif-bold")
START_CLEARANCE_M = 0.4  # robot start to any obstacle: Pepper's 0.225 m skirt plus room to turn
CAMERA_STREAM = 1  # the cameras draw from their own stream of each trial's seed
CARTON_STREAM = 2  # and so do the medicine cartons: worlds without cartons stay as they were


class TableSpec(_Ranges):
    height_m: tuple[float, float] = _range(0.68, 0.78)
    width_m: tuple[float, float] = _range(0.9, 1.4)  # along the edge the robot faces
    depth_m: tuple[float, float] = _range(0.6, 0.8)
    colours: tuple[Rgb, ...] = ((0.55, 0.38, 0.22), (0.72, 0.56, 0.38), (0.85, 0.85, 0.82), (0.3, 0.22, 0.16))

    @field_validator("height_m")
    @classmethod
    def _reachable_height(cls, v):
        if v[0] < 0.3 or v[1] > 1.0:
            raise ValueError(f"table height must stay within [0.3, 1.0] m, got {list(v)}")
        return v


class BottleSpec(_Ranges):
    shapes: tuple[str, ...] = BOTTLE_SHAPE_NAMES
    height_m: tuple[float, float] = _range(0.16, 0.21)
    diameter_m: tuple[float, float] = _range(0.05, 0.065)
    mass_kg: tuple[float, float] = _range(0.05, 0.18)
    body_colours: tuple[Rgb, ...] = ((0.75, 0.88, 0.95), (0.2, 0.55, 0.3), (0.85, 0.2, 0.15), (0.95, 0.95, 0.92))
    label_colours: tuple[Rgb, ...] = ((0.95, 0.95, 0.9), (0.15, 0.3, 0.75), (0.95, 0.8, 0.2), (0.8, 0.1, 0.1))
    cap_colours: tuple[Rgb, ...] = ((0.1, 0.3, 0.8), (0.9, 0.9, 0.9), (0.85, 0.1, 0.1), (0.1, 0.6, 0.2))
    # Distance of the bottle's axis from the table edge facing the robot (the reference needs a few cm).
    edge_offset_m: tuple[float, float] = _range(0.05, 0.09)
    # Position along that edge, from its centre.
    along_edge_m: tuple[float, float] = _range(-0.25, 0.25)

    @field_validator("mass_kg")
    @classmethod
    def _light(cls, v):
        if v[0] <= 0 or v[1] > BOTTLE_MAX_MASS_KG:
            raise ValueError(f"bottle mass must be within (0, {BOTTLE_MAX_MASS_KG}] kg, got {list(v)}")
        return v

    @field_validator("shapes")
    @classmethod
    def _known_shapes(cls, v):
        unknown = [s for s in v if s not in BOTTLE_SHAPE_NAMES]
        if unknown or not v:
            raise ValueError(f"bottle shapes must be a non-empty subset of {list(BOTTLE_SHAPE_NAMES)}, got {list(v)}")
        return v


class DistractorSpec(_Ranges):
    count: tuple[int, int] = (0, 3)
    kinds: tuple[str, ...] = DISTRACTOR_KINDS
    # Kept at least this far from the bottle so that a grasp is not blocked by design.
    min_gap_m: float = Field(0.12, ge=0)

    @field_validator("kinds")
    @classmethod
    def _known_kinds(cls, v):
        unknown = [k for k in v if k not in DISTRACTOR_KINDS]
        if unknown:
            raise ValueError(f"unknown distractor kinds {unknown}; use {list(DISTRACTOR_KINDS)}")
        return v

    @field_validator("count")
    @classmethod
    def _count(cls, v):
        if v[0] < 0 or v[1] > 8:
            raise ValueError(f"distractor count must be within [0, 8], got {list(v)}")
        return v


class CartonSpec(_Ranges):
    """Medicine cartons on the table, each printed with a drug's name (none unless a scenario asks).

    A carton stands on its long edge near the edge the robot faces, its broad printed faces turned within
    `yaw_spread_deg` of facing the room. The default sizes span small to large blister-pack cartons (a chosen
    range, not a measured catalogue); a carton with its blisters weighs a few tens of grams. With
    `look_alike` every carton of a world shares its size, colours and font, so only the names tell them apart.
    """

    count: tuple[int, int] = (0, 0)
    names: tuple[str, ...] = DRUG_NAMES
    thickness_m: tuple[float, float] = _range(0.018, 0.035)
    width_m: tuple[float, float] = _range(0.085, 0.125)
    height_m: tuple[float, float] = _range(0.05, 0.075)
    mass_kg: tuple[float, float] = _range(0.02, 0.08)
    look_alike: bool = True
    yaw_spread_deg: tuple[float, float] = _range(-35.0, 35.0)
    edge_offset_m: tuple[float, float] = _range(0.04, 0.10)  # the carton's centre from the robot-facing edge
    fonts: tuple[str, ...] = PRINT_FONT_NAMES
    board_colours: tuple[Rgb, ...] = ((0.96, 0.96, 0.94), (0.98, 0.95, 0.86), (0.9, 0.93, 0.97))
    band_colours: tuple[Rgb, ...] = ((0.12, 0.35, 0.67), (0.75, 0.12, 0.14), (0.1, 0.5, 0.3), (0.95, 0.6, 0.1))
    ink_colours: tuple[Rgb, ...] = ((0.09, 0.11, 0.16), (0.1, 0.2, 0.5), (0.45, 0.05, 0.1))
    friction: float = Field(0.5, gt=0, le=2.0)  # coated paperboard on rubber and wood (a typical value, not measured)
    min_gap_m: float = Field(0.03, ge=0)  # between two cartons' footprints
    # Every carton after the first stands within this of it along the edge, so look-alikes share a view.
    cluster_m: float = Field(0.3, gt=0, le=2.0)

    @field_validator("names")
    @classmethod
    def _printable_names(cls, v):
        bad = [
            n for n in v if not (isinstance(n, str) and n.strip() and n.isascii() and n.isprintable() and len(n) <= 24)
        ]
        if bad or len(set(v)) != len(v):
            raise ValueError(
                f"carton names must be distinct printable ASCII words of 1-24 characters, got {bad or list(v)}"
            )
        return v

    @field_validator("fonts")
    @classmethod
    def _known_fonts(cls, v):
        unknown = [f for f in v if f not in PRINT_FONT_NAMES]
        if unknown or not v:
            raise ValueError(f"carton fonts must be a non-empty subset of {list(PRINT_FONT_NAMES)}, got {list(v)}")
        return v

    @model_validator(mode="after")
    def _enough_names(self):
        if not 0 <= self.count[0] <= self.count[1] <= 6:
            raise ValueError(f"carton count must be within [0, 6], got {list(self.count)}")
        if self.count[1] > len(self.names):
            raise ValueError(f"carton count up to {self.count[1]} needs as many names, got {len(self.names)}")
        return self


class LightingSpec(_Ranges):
    ambient: tuple[float, float] = _range(0.45, 0.7)
    diffuse: tuple[float, float] = _range(0.4, 0.7)
    specular: tuple[float, float] = _range(0.05, 0.25)
    elevation_deg: tuple[float, float] = _range(35.0, 80.0)
    azimuth_deg: tuple[float, float] = _range(-180.0, 180.0)


class RobotStartSpec(_Ranges):
    distance_m: tuple[float, float] = _range(0.5, 3.0)  # from the bottle
    heading_rad: tuple[float, float] = _range(-math.pi, math.pi)  # 0: facing the bottle

    @field_validator("distance_m")
    @classmethod
    def _positive(cls, v):
        if v[0] <= 0:
            raise ValueError(f"start distance must be positive, got {list(v)}")
        return v


class CameraSpreadSpec(_Ranges):
    """How far each simulated robot's cameras are from nominal, drawn per robot (seed and trial). The default
    spread matches published calibrations of Pepper's top camera: fx about 7 % off nominal, cy about 9 px at
    640x480 (≈ 0.9° of tilt), barrel distortion; the mounting a fraction of a degree off the URDF."""

    focal_scale: tuple[float, float] = _range(0.93, 1.07)  # fx against nominal
    aspect_scale: tuple[float, float] = _range(0.99, 1.01)  # fy / fx against nominal
    centre_offset_px: tuple[float, float] = _range(-9.0, 9.0)  # cx and cy, each, at 640x480
    k1: tuple[float, float] = _range(-0.15, 0.0)
    k2: tuple[float, float] = _range(-0.02, 0.08)
    tangential: tuple[float, float] = _range(-0.002, 0.002)  # p1 and p2, each
    mount_tilt_deg: tuple[float, float] = _range(-0.5, 0.5)  # pitch, roll and yaw of the mounting, each

    @classmethod
    def datasheet(cls) -> CameraSpreadSpec:
        """No spread: every robot's cameras exactly as the datasheet has them (and as the software assumes)."""
        return cls(
            focal_scale=(1.0, 1.0),
            aspect_scale=(1.0, 1.0),
            centre_offset_px=(0.0, 0.0),
            k1=(0.0, 0.0),
            k2=(0.0, 0.0),
            tangential=(0.0, 0.0),
            mount_tilt_deg=(0.0, 0.0),
        )


class NoiseSpec(_Spec):
    odometry_fraction: float = Field(0.0, ge=0, le=0.5)  # odometry error per metre or radian moved
    actuation_fraction: float = Field(0.0, ge=0, le=0.5)  # base motion error per metre or radian moved


class ScenarioSpec(_Spec):
    name: str = "default"
    seed: int = 0
    trials: int = Field(50, ge=1)
    room_size_m: tuple[float, float] = (6.0, 6.0)
    table: TableSpec = TableSpec()
    target: TargetSpec = TargetSpec()
    bottle: BottleSpec = BottleSpec()
    can: CanSpec = CanSpec()
    paper_cup: PaperCupSpec = PaperCupSpec()
    distractors: DistractorSpec = DistractorSpec()
    cartons: CartonSpec = CartonSpec()
    lighting: LightingSpec = LightingSpec()
    robot: RobotStartSpec = RobotStartSpec()
    noise: NoiseSpec = NoiseSpec()
    camera: CameraSpreadSpec = CameraSpreadSpec()


def generate_world(spec: ScenarioSpec, trial: int) -> WorldSpec:
    """The world of one trial; identical for the same spec, seed and trial."""
    if not 0 <= trial < spec.trials:
        raise ScenarioError(f"trial {trial} is outside the scenario's 0..{spec.trials - 1}")
    rng = np.random.default_rng([spec.seed, trial])
    t = spec.table
    table_height = _uniform(rng, t.height_m)
    table_width = _uniform(rng, t.width_m)
    table_depth = _uniform(rng, t.depth_m)
    # The table stands near the room's far wall, edge facing the room's centre.
    room_x, room_y = spec.room_size_m
    table_yaw = math.pi  # its robot-facing edge looks towards -x
    centre = (room_x / 2 - 0.6 - table_depth / 2, float(rng.uniform(-0.4, 0.4)))
    table = TableWorld(centre, table_yaw, table_width, table_depth, table_height, _choice(rng, t.colours))

    b = spec.bottle
    edge_offset = _uniform(rng, b.edge_offset_m)
    along = _uniform(rng, b.along_edge_m)
    along = max(-table_width / 2 + 0.1, min(table_width / 2 - 0.1, along))
    edge_normal = np.array([math.cos(table_yaw), math.sin(table_yaw)])
    edge_dir = np.array([-edge_normal[1], edge_normal[0]])
    edge_mid = np.array(centre) + edge_normal * table_depth / 2
    bottle_xy = edge_mid - edge_normal * edge_offset + edge_dir * along
    bottle = Placed(
        kind="bottle",
        shape=_choice(rng, b.shapes),
        position_m=(float(bottle_xy[0]), float(bottle_xy[1]), table_height),
        yaw_rad=float(rng.uniform(-math.pi, math.pi)),
        height_m=_uniform(rng, b.height_m),
        width_m=_uniform(rng, b.diameter_m),
        mass_kg=_uniform(rng, b.mass_kg),
        colour=_choice(rng, b.body_colours),
        label_colour=_choice(rng, b.label_colours),
        cap_colour=_choice(rng, b.cap_colours),
        texture_seed=int(rng.integers(1 << 30)),
    )
    bottle = target_of_kind(spec.target, spec.can, spec.paper_cup, spec.cartons, (spec.seed, trial), bottle, table_yaw)

    distractors = []
    d = spec.distractors
    for _ in range(int(rng.integers(d.count[0], d.count[1] + 1)) if d.kinds else 0):
        kind = _choice(rng, d.kinds)
        size = {
            "cup": (0.09, 0.08),
            "mug": (0.10, 0.085),
            "vase": (0.22, 0.10),
            "box": (0.12, 0.15),
            "book": (0.04, 0.22),
        }[kind]
        for _attempt in range(20):
            xy = (
                np.array(centre)
                + edge_dir * rng.uniform(-table_width / 2 + 0.08, table_width / 2 - 0.08)
                + edge_normal * rng.uniform(-table_depth / 2 + 0.08, table_depth / 2 - 0.08)
            )
            clear_of_bottle = np.linalg.norm(xy - bottle_xy) >= d.min_gap_m + size[1] / 2
            clear_of_others = all(
                np.linalg.norm(xy - np.array(o.position_m[:2])) >= 0.5 * (size[1] + o.width_m) + 0.02
                for o in distractors
            )
            if clear_of_bottle and clear_of_others:
                distractors.append(
                    Placed(
                        kind=kind,
                        position_m=(float(xy[0]), float(xy[1]), table_height),
                        yaw_rad=float(rng.uniform(-math.pi, math.pi)),
                        height_m=size[0],
                        width_m=size[1],
                        mass_kg=DISTRACTOR_MASS_KG[kind],
                        colour=tuple(float(c) for c in rng.uniform(0.15, 0.9, 3)),
                        texture_seed=int(rng.integers(1 << 30)),
                    )
                )
                break

    distractors += _cartons(spec.cartons, spec.seed, trial, table, bottle, distractors)
    furniture = _furniture(rng, spec.room_size_m)

    li = spec.lighting
    elevation, azimuth = math.radians(_uniform(rng, li.elevation_deg)), math.radians(_uniform(rng, li.azimuth_deg))
    lighting = Lighting(
        _uniform(rng, li.ambient),
        _uniform(rng, li.diffuse),
        _uniform(rng, li.specular),
        (math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)),
    )

    # Start anywhere within the distance band, on the room's side of the table, at any heading.
    r = spec.robot
    for _attempt in range(100):
        distance = _uniform(rng, r.distance_m)
        bearing = float(rng.uniform(-math.pi / 2.5, math.pi / 2.5))  # seen from the bottle, away from the table
        away = np.array([math.cos(table_yaw + bearing), math.sin(table_yaw + bearing)])
        xy = bottle_xy + away * distance
        clear_of_table = _distance_to_table(xy, table) > START_CLEARANCE_M
        clear_of_furniture = all(
            _distance_to_box(xy, f.centre_m, f.yaw_rad, (f.width_m / 2, f.depth_m / 2)) > START_CLEARANCE_M
            for f in furniture
        )
        inside = abs(xy[0]) < room_x / 2 - START_CLEARANCE_M and abs(xy[1]) < room_y / 2 - START_CLEARANCE_M
        if clear_of_table and clear_of_furniture and inside:
            break
    else:
        raise ScenarioError("robot.distance_m: no start position fits in the room clear of the furniture")
    facing_bottle = math.atan2(bottle_xy[1] - xy[1], bottle_xy[0] - xy[0])
    heading = facing_bottle + _uniform(rng, r.heading_rad)
    robot_start = (float(xy[0]), float(xy[1]), math.atan2(math.sin(heading), math.cos(heading)))

    return WorldSpec(
        scenario=spec.name,
        seed=spec.seed,
        trial=trial,
        room_size_m=spec.room_size_m,
        table=table,
        target=bottle,
        distractors=tuple(distractors),
        furniture=furniture,
        lighting=lighting,
        robot_start=robot_start,
        odometry_noise=spec.noise.odometry_fraction,
        actuation_noise=spec.noise.actuation_fraction,
        cameras=draw_cameras(spec.camera, spec.seed, trial),
    )


def draw_cameras(spread: CameraSpreadSpec, seed: int, trial: int) -> dict[str, TrueCamera]:
    """Both cameras of one simulated robot, from their own random stream (the world's draws stay as they were)."""
    rng = np.random.default_rng([seed, trial, CAMERA_STREAM])
    cameras = {}
    for name in CAMERAS:
        tilt = [math.radians(_uniform(rng, spread.mount_tilt_deg)) for _ in range(3)]
        cameras[name] = TrueCamera(
            focal_scale=_uniform(rng, spread.focal_scale),
            aspect_scale=_uniform(rng, spread.aspect_scale),
            centre_offset_px=(_uniform(rng, spread.centre_offset_px), _uniform(rng, spread.centre_offset_px)),
            distortion=(
                _uniform(rng, spread.k1),
                _uniform(rng, spread.k2),
                _uniform(rng, spread.tangential),
                _uniform(rng, spread.tangential),
                0.0,
            ),
            mount_rpy_rad=(tilt[0], tilt[1], tilt[2]),
        )
    return cameras


def _cartons(
    spec: CartonSpec, seed: int, trial: int, table: TableWorld, bottle: Placed, others: list[Placed]
) -> list[Placed]:
    """The trial's cartons along the robot-facing edge, clear of the bottle, the other objects and each other.

    Where the target is itself a carton, the others bear other names, and look-alikes share its look, stand as it
    does and gather round it."""
    rng = np.random.default_rng([seed, trial, CARTON_STREAM])
    count = int(rng.integers(spec.count[0], spec.count[1] + 1))
    if count == 0:
        return []
    target_carton = bottle.kind == "carton"
    pool = [n for n in spec.names if not (target_carton and n == bottle.label_text)]
    names = [pool[i] for i in rng.permutation(len(pool))[:count]]
    edge_normal = np.array([math.cos(table.yaw_rad), math.sin(table.yaw_rad)])
    edge_dir = np.array([-edge_normal[1], edge_normal[0]])
    edge_mid = np.array(table.centre_m) + edge_normal * table.depth_m / 2

    def draw_look():
        return carton_look(rng, spec)

    shared = draw_look()
    first_along = None
    if target_carton and spec.look_alike:
        shared = {k: getattr(bottle, k) for k in (*shared, "standing")}
        first_along = float(np.dot(np.array(bottle.position_m[:2]) - edge_mid, edge_dir))
    placed: list[Placed] = []
    for name in names:
        look = shared if spec.look_alike else draw_look()
        radius = 0.5 * math.hypot(look["width_m"], look["depth_m"])
        lo, hi = -table.width_m / 2 + radius + 0.02, table.width_m / 2 - radius - 0.02
        if first_along is not None:
            lo, hi = max(lo, first_along - spec.cluster_m), min(hi, first_along + spec.cluster_m)
        for _attempt in range(40):
            along = float(rng.uniform(lo, hi)) if hi > lo else lo
            xy = edge_mid - edge_normal * _uniform(rng, spec.edge_offset_m) + edge_dir * along
            clear_of_bottle = np.linalg.norm(xy - np.array(bottle.position_m[:2])) >= radius + bottle.width_m / 2 + 0.08
            clear_of_others = all(
                np.linalg.norm(xy - np.array(o.position_m[:2]))
                >= radius + 0.5 * max(o.width_m, math.hypot(o.width_m, o.depth_m)) + spec.min_gap_m
                for o in [*others, *placed]
            )
            if clear_of_bottle and clear_of_others:
                first_along = along if first_along is None else first_along
                placed.append(
                    Placed(
                        kind="carton",
                        position_m=(float(xy[0]), float(xy[1]), table.height_m),
                        yaw_rad=facing_yaw(rng, spec, table.yaw_rad),
                        mass_kg=_uniform(rng, spec.mass_kg),
                        label_text=name,
                        texture_seed=int(rng.integers(1 << 30)),
                        **look,
                    )
                )
                break
    return placed


def _furniture(rng: np.random.Generator, room_size_m: tuple[float, float]) -> tuple[Furniture, ...]:
    """Three pieces against the walls away from the table (which stands by the +x wall) and the door."""
    sx, sy = room_size_m
    pieces = []
    for wall in ("-x", "+y", "-y"):
        width, depth, height = float(rng.uniform(0.6, 1.0)), 0.4, float(rng.uniform(0.8, 1.6))
        colour = tuple(float(c) for c in rng.uniform(0.25, 0.8, 3))
        if wall == "-x":
            centre, yaw = (-sx / 2 + 0.05 + depth / 2, float(rng.uniform(-sy / 2 + 0.7, -0.5))), math.pi / 2
        else:
            y = sy / 2 - 0.05 - depth / 2
            centre, yaw = (float(rng.uniform(-sx / 2 + 0.8, sx / 2 - 2.0)), y if wall == "+y" else -y), 0.0
        pieces.append(Furniture(centre, yaw, width, depth, height, colour))
    return tuple(pieces)


def _distance_to_box(xy, centre, yaw_rad: float, half_extents) -> float:
    """Distance from a floor point to a rectangle's footprint (0 inside)."""
    c, s = math.cos(-yaw_rad), math.sin(-yaw_rad)
    dx, dy = xy[0] - centre[0], xy[1] - centre[1]
    local = np.array([c * dx - s * dy, s * dx + c * dy])
    return float(np.linalg.norm(np.maximum(np.abs(local) - np.asarray(half_extents), 0.0)))


def _distance_to_table(xy: np.ndarray, table: TableWorld) -> float:
    return _distance_to_box(xy, table.centre_m, table.yaw_rad, (table.depth_m / 2, table.width_m / 2))


def load_scenario(path: str | Path | None = None) -> ScenarioSpec:
    """A spec from a JSON file (the default scenario when no path is given)."""
    path = Path(path) if path is not None else DEFAULT_SCENARIO_PATH
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"scenario file {path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ScenarioError(f"scenario file {path} is not valid JSON: {e}") from None
    return parse_scenario(data)


def parse_scenario(data: dict) -> ScenarioSpec:
    try:
        return ScenarioSpec.model_validate(data)
    except ValidationError as e:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in err['loc']) or 'spec'}: {err['msg'].removeprefix('Value error, ')}"
            for err in e.errors()
        )
        raise ScenarioError(f"invalid scenario: {problems}") from None
