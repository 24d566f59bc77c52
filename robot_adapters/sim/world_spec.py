"""The concrete world of one scenario trial, as `scenario.generate_world` draws it: the table, the objects on it,
the furniture, the light, the robot's start and its cameras as they really are."""

from __future__ import annotations

from dataclasses import dataclass, field

Rgb = tuple[float, float, float]


@dataclass(frozen=True)
class Placed:
    """An object standing on the table or floor: position of its base centre, yaw, size, colours."""

    kind: str
    position_m: tuple[float, float, float]
    yaw_rad: float
    height_m: float
    width_m: float  # diameter for round objects
    mass_kg: float
    colour: Rgb
    shape: str = ""
    label_colour: Rgb = (1.0, 1.0, 1.0)
    cap_colour: Rgb = (1.0, 1.0, 1.0)
    texture_seed: int = 0
    # Printed cartons: the name on them, their thickness (width_m is along their broad face), print and ink.
    label_text: str = ""
    depth_m: float = 0.0
    font: str = ""
    ink_colour: Rgb = (0.0, 0.0, 0.0)
    standing: bool = False  # a carton stood on its end (its long side up, the name printed up it), not on its edge
    friction: float | None = None  # against the hand and the table; None: the simulator's default


@dataclass(frozen=True)
class TableWorld:
    centre_m: tuple[float, float]
    yaw_rad: float  # the table's +x axis points from its centre towards the edge the robot faces
    width_m: float
    depth_m: float
    height_m: float
    colour: Rgb


@dataclass(frozen=True)
class Furniture:
    """A cabinet or shelf standing against a wall: an obstacle for the base and clutter for the cameras."""

    centre_m: tuple[float, float]
    yaw_rad: float  # its width runs along its local x
    width_m: float
    depth_m: float
    height_m: float
    colour: Rgb


@dataclass(frozen=True)
class Lighting:
    ambient: float
    diffuse: float
    specular: float
    direction: tuple[float, float, float]


@dataclass(frozen=True)
class TrueCamera:
    """One simulated camera as it really is, against the nominal one the software assumes."""

    focal_scale: float = 1.0
    aspect_scale: float = 1.0
    centre_offset_px: tuple[float, float] = (0.0, 0.0)  # (cx, cy) at 640x480
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)  # OpenCV's k1 k2 p1 p2 k3
    mount_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # about the optical frame's x, y, z

    @property
    def nominal(self) -> bool:
        return self == TrueCamera()


NOMINAL_CAMERAS = {"top": TrueCamera(), "bottom": TrueCamera()}


@dataclass(frozen=True)
class WorldSpec:
    scenario: str
    seed: int
    trial: int
    room_size_m: tuple[float, float]
    table: TableWorld
    target: Placed  # the object a session fetches: a bottle, a can, a cup or a carton
    distractors: tuple[Placed, ...]
    furniture: tuple[Furniture, ...]
    lighting: Lighting
    robot_start: tuple[float, float, float]  # x, y, yaw in the world
    odometry_noise: float
    actuation_noise: float
    cameras: dict[str, TrueCamera] = field(default_factory=lambda: dict(NOMINAL_CAMERAS))
