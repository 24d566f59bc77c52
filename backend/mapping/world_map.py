"""What the robot has perceived, in the odometry frame, kept for a session: objects, support surfaces, obstacles.

Every look updates it. A detection with a measured position is associated with the mapped object of its
label nearest it (within a gate that widens with both uncertainties) and fused into it by inverse
variance, or starts a new one. A mapped object that a look should have seen (in front of the camera,
inside the image, within the range the detector finds objects at) and did not is counted missed; after
`forget_after_misses` such looks in a row it is forgotten. Odometry drifts: when it is re-anchored, the
whole map moves with the correction.

Pure data and geometry: no robot, no I/O. Snapshots (`MapSnapshot`) are what crosses the API, the bus and
the session store.
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from backend.config import MappingSettings
from backend.errors import GeometryError, MapError
from backend.geometry.transforms import apply, invert
from backend.perception.detection import Detection
from robot_adapters.floor_sensors import LASER_RANGE_M, SEGMENT_WIDTH_RAD, FloorScan
from robot_adapters.interface import CameraFrame

IMAGE_MARGIN_PX = 8  # an object this close to the image border may be cut off: not expected to be detected


@dataclass(frozen=True)
class SeenObject:
    """A detection of one look, placed in the odometry frame where its depth was measured."""

    label: str
    score: float
    point_odom_m: NDArray[np.float64]
    uncertainty_m: float
    is_target: bool = False


@dataclass
class MappedObject:
    object_id: int
    label: str
    point_odom_m: NDArray[np.float64]
    uncertainty_m: float
    first_seen_s: float
    last_seen_s: float
    score: float
    looks: int = 1
    misses: int = 0  # looks in a row that should have seen it and did not
    is_target: bool = False


@dataclass
class MappedSurface:
    """The surface the target stands on: its height, the front edge where measured, the extent seen on it."""

    height_m: float
    uncertainty_m: float
    edge_point_odom_m: NDArray[np.float64] | None = None
    edge_direction_odom: NDArray[np.float64] | None = None
    seen_min_xy_m: NDArray[np.float64] | None = None
    seen_max_xy_m: NDArray[np.float64] | None = None


# Obstacles found by the floor-level sensors (the lasers, and the base's security distance, which watches
# them): a laser that now sees past one clears it. What the arm protection stopped for (a table top, at
# arm height) the lasers cannot see, and it stays.
FLOOR_SENSED = frozenset({"lasers", "security distance"})


@dataclass(frozen=True)
class MappedObstacle:
    point_odom_m: NDArray[np.float64]  # (x, y) on the floor
    source: str  # what found it: "security distance", "collision", a sensor's name
    time_s: float


class MappedObjectRecord(BaseModel):
    model_config = ConfigDict(frozen=True)

    object_id: int
    label: str
    point_odom_m: list[float] = Field(min_length=3, max_length=3)
    uncertainty_m: float
    first_seen_s: float
    last_seen_s: float
    score: float
    looks: int
    misses: int
    is_target: bool


class MappedSurfaceRecord(BaseModel):
    model_config = ConfigDict(frozen=True)

    height_m: float
    uncertainty_m: float
    edge_point_odom_m: list[float] | None = None
    edge_direction_odom: list[float] | None = None
    seen_min_xy_m: list[float] | None = None
    seen_max_xy_m: list[float] | None = None


class MappedObstacleRecord(BaseModel):
    model_config = ConfigDict(frozen=True)

    point_odom_m: list[float] = Field(min_length=2, max_length=2)
    source: str
    time_s: float


class MapSnapshot(BaseModel):
    """The map at one moment, JSON-safe: the API's `/api/map`, the bus's `map`, a session's map events."""

    model_config = ConfigDict(frozen=True)

    time_s: float
    objects: list[MappedObjectRecord] = Field(default_factory=list)
    surface: MappedSurfaceRecord | None = None
    obstacles: list[MappedObstacleRecord] = Field(default_factory=list)


def _finite_point(values: ArrayLike, size: int, what: str) -> NDArray[np.float64]:
    point = np.asarray(values, dtype=float).reshape(-1)
    if point.shape != (size,) or not np.all(np.isfinite(point)):
        raise MapError(f"{what} must be {size} finite numbers, got {values!r}")
    return point


def _rounded(values: NDArray[np.float64] | None) -> list[float] | None:
    return None if values is None else [round(float(v), 4) for v in values]


def _seen_through(
    point_xy: NDArray[np.float64],
    origins: NDArray[np.float64],
    bearings: NDArray[np.float64],
    ranges: NDArray[np.float64],
    margin_m: float,
) -> bool:
    """Does some laser segment see past this point (in the base frame), its return further than the point
    by more than `margin_m`? Then the floor there is free."""
    offsets = point_xy - origins
    along = offsets[:, 0] * np.cos(bearings) + offsets[:, 1] * np.sin(bearings)
    across = -offsets[:, 0] * np.sin(bearings) + offsets[:, 1] * np.cos(bearings)
    inside = np.abs(across) <= np.maximum(along, 0.0) * math.tan(SEGMENT_WIDTH_RAD / 2)
    return bool(np.any(inside & (along > 0.0) & (along < ranges - margin_m)))


def _locked(method: Callable) -> Callable:
    """The planner's thread writes the map while the app's threads read it: one at a time."""

    @functools.wraps(method)
    def locked(self: WorldMap, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)

    return locked


def _contains(box_xyxy: Sequence[float], u: float, v: float) -> bool:
    x0, y0, x1, y1 = box_xyxy
    return x0 <= u <= x1 and y0 <= v <= y1


def _gate_m(settings: MappingSettings, a_m: float, b_m: float) -> float:
    return max(settings.gate_m, 3.0 * math.hypot(a_m, b_m))


@dataclass
class WorldMap:
    settings: MappingSettings = field(default_factory=MappingSettings)
    objects: dict[int, MappedObject] = field(default_factory=dict)
    surface: MappedSurface | None = None
    obstacles: list[MappedObstacle] = field(default_factory=list)
    time_s: float = 0.0
    _next_id: int = 1
    _lock: threading.RLock = field(default_factory=threading.RLock, repr=False, compare=False)

    # -- looks -------------------------------------------------------------------------------------------

    @_locked
    def observe(
        self,
        frame: CameraFrame,
        seen: Sequence[SeenObject],
        time_s: float | None = None,
        boxes: Sequence[Detection] = (),
    ) -> list[int]:
        """One look: each seen object fused into the map or added; objects the look should have seen and did
        not counted missed (and forgotten after enough). `boxes` are all the look's detections, placed or
        not: an object inside a box of its label was seen, though not measured. Returns the map ids of
        `seen`, in order."""
        now = frame.capture_time_s if time_s is None else float(time_s)
        if not math.isfinite(now):
            raise MapError(f"a look's time must be finite, got {now}")
        for s in seen:
            _finite_point(s.point_odom_m, 3, "a seen object's position")
            if not (math.isfinite(s.uncertainty_m) and s.uncertainty_m > 0):
                raise MapError(f"a seen object's uncertainty must be finite and positive, got {s.uncertainty_m}")
        self.time_s = max(self.time_s, now)
        ids: list[int] = []
        matched: set[int] = set()
        for s in seen:
            found = self._associate(s, matched)
            if found is None:
                found = self._add(s, now)
            else:
                self._fuse(found, s, now)
            matched.add(found.object_id)
            ids.append(found.object_id)
            if s.is_target:
                self.set_target(found.object_id)
        self._count_misses(frame, matched, boxes)
        return ids

    def _associate(self, s: SeenObject, taken: set[int]) -> MappedObject | None:
        best: tuple[float, MappedObject] | None = None
        for obj in self.objects.values():
            if obj.object_id in taken or obj.label.lower() != s.label.lower():
                continue
            gap = float(np.linalg.norm(obj.point_odom_m - s.point_odom_m))
            if gap <= _gate_m(self.settings, obj.uncertainty_m, s.uncertainty_m) and (best is None or gap < best[0]):
                best = (gap, obj)
        return None if best is None else best[1]

    def _add(self, s: SeenObject, now: float) -> MappedObject:
        if len(self.objects) >= self.settings.max_objects:  # the stalest goes: it is the least likely still there
            stalest = min(self.objects.values(), key=lambda o: (o.is_target, o.last_seen_s))
            del self.objects[stalest.object_id]
        obj = MappedObject(
            self._next_id,
            s.label,
            np.array(s.point_odom_m, dtype=float),
            float(s.uncertainty_m),
            now,
            now,
            float(s.score),
        )
        self._next_id += 1
        self.objects[obj.object_id] = obj
        return obj

    @staticmethod
    def _fuse(obj: MappedObject, s: SeenObject, now: float) -> None:
        w_map, w_new = obj.uncertainty_m**-2, s.uncertainty_m**-2
        obj.point_odom_m = (w_map * obj.point_odom_m + w_new * np.asarray(s.point_odom_m, float)) / (w_map + w_new)
        obj.uncertainty_m = float((w_map + w_new) ** -0.5)
        obj.last_seen_s = max(obj.last_seen_s, now)
        obj.score = max(obj.score, float(s.score))
        obj.looks += 1
        obj.misses = 0

    def _count_misses(self, frame: CameraFrame, matched: set[int], boxes: Sequence[Detection]) -> None:
        T_base_odom = invert(frame.base_odometry.T_odom_base())
        camera_base = frame.T_base_camera[:3, 3]
        width, height = frame.intrinsics.width_px, frame.intrinsics.height_px
        for obj in list(self.objects.values()):
            if obj.object_id in matched:
                continue
            point_base = apply(T_base_odom, obj.point_odom_m)
            if float(np.linalg.norm(point_base - camera_base)) > self.settings.expect_seen_within_m:
                continue
            try:
                u, v = frame.image_px(point_base)
            except GeometryError:
                continue  # behind the camera
            inside = (
                IMAGE_MARGIN_PX <= u <= width - IMAGE_MARGIN_PX and IMAGE_MARGIN_PX <= v <= height - IMAGE_MARGIN_PX
            )
            if not inside:
                continue
            label = obj.label.casefold()
            if any(b.label.casefold() == label and _contains(b.box_xyxy_px, u, v) for b in boxes):
                continue  # seen where the map has it, only not measured this time
            obj.misses += 1
            if obj.misses >= self.settings.forget_after_misses:
                del self.objects[obj.object_id]

    # -- the target, the surface, obstacles -------------------------------------------------------------

    @property
    def target(self) -> MappedObject | None:
        with self._lock:
            return next((o for o in self.objects.values() if o.is_target), None)

    @_locked
    def position_of(self, object_id: int) -> NDArray[np.float64]:
        """Where the map has an object, in the odometry frame (a copy)."""
        if object_id not in self.objects:
            raise MapError(f"no mapped object {object_id}; the map has {sorted(self.objects)}")
        return self.objects[object_id].point_odom_m.copy()

    @_locked
    def set_target(self, object_id: int) -> MappedObject:
        """Make one mapped object the target (the operator's click, or the planner's track)."""
        if object_id not in self.objects:
            raise MapError(f"no mapped object {object_id}; the map has {sorted(self.objects)}")
        for obj in self.objects.values():
            obj.is_target = obj.object_id == object_id
        return self.objects[object_id]

    @_locked
    def measure_surface(
        self,
        height_m: float,
        uncertainty_m: float,
        edge_point_odom_m: ArrayLike | None = None,
        edge_direction_odom: ArrayLike | None = None,
        seen_points_odom_m: ArrayLike | None = None,
    ) -> MappedSurface:
        """The target's surface as the planner measured it; the extent grows with every point seen on it."""
        if not (math.isfinite(height_m) and math.isfinite(uncertainty_m) and uncertainty_m > 0):
            raise MapError(
                f"a surface height must be finite with a positive uncertainty, got {height_m}, {uncertainty_m}"
            )
        previous = self.surface
        surface = MappedSurface(float(height_m), float(uncertainty_m))
        if previous is not None:
            surface.seen_min_xy_m, surface.seen_max_xy_m = previous.seen_min_xy_m, previous.seen_max_xy_m
            surface.edge_point_odom_m, surface.edge_direction_odom = (
                previous.edge_point_odom_m,
                previous.edge_direction_odom,
            )
        if edge_point_odom_m is not None and edge_direction_odom is not None:
            surface.edge_point_odom_m = _finite_point(edge_point_odom_m, 3, "an edge point")
            direction = _finite_point(edge_direction_odom, 3, "an edge direction")
            norm = float(np.linalg.norm(direction))
            if norm < 1e-9:
                raise MapError("an edge direction must not be zero")
            surface.edge_direction_odom = direction / norm
        if seen_points_odom_m is not None:
            points = np.asarray(seen_points_odom_m, dtype=float).reshape(-1, 3)[:, :2]
            if not np.all(np.isfinite(points)):
                raise MapError("points seen on a surface must be finite")
            if len(points):
                lo, hi = points.min(axis=0), points.max(axis=0)
                if surface.seen_min_xy_m is not None and surface.seen_max_xy_m is not None:
                    lo, hi = np.minimum(lo, surface.seen_min_xy_m), np.maximum(hi, surface.seen_max_xy_m)
                surface.seen_min_xy_m, surface.seen_max_xy_m = lo, hi
        self.surface = surface
        return surface

    @_locked
    def add_obstacle(self, point_odom_m: ArrayLike, source: str, time_s: float) -> None:
        """A point of something the base must keep clear of, on the floor (x, y)."""
        point = _finite_point(np.asarray(point_odom_m, dtype=float).reshape(-1)[:2], 2, "an obstacle point")
        self._add_obstacles([point], source, time_s)

    def _add_obstacles(self, points: Sequence[NDArray[np.float64]], source: str, time_s: float) -> None:
        """Each point merges into the mapped obstacle nearest it, if within `obstacle_merge_m`, else is new."""
        if not math.isfinite(time_s):
            raise MapError(f"an obstacle's time must be finite, got {time_s}")
        known = np.array([o.point_odom_m for o in self.obstacles], dtype=float).reshape(-1, 2)
        for point in points:
            if len(known):
                distances = np.linalg.norm(known - point, axis=1)
                i = int(np.argmin(distances))
                if distances[i] <= self.settings.obstacle_merge_m:
                    old = self.obstacles[i]
                    self.obstacles[i] = MappedObstacle(old.point_odom_m, source, max(old.time_s, float(time_s)))
                    continue
            self.obstacles.append(MappedObstacle(np.asarray(point, dtype=float), source, float(time_s)))
            known = np.vstack([known, point])
        del self.obstacles[: max(0, len(self.obstacles) - self.settings.max_obstacles)]  # the oldest go first

    @_locked
    def observe_floor(self, scan: FloorScan, T_odom_base: ArrayLike) -> int:
        """A floor scan, taken with the base at `T_odom_base`: the floor a laser saw free up to its return
        clears the obstacles mapped there from the floor sensors (what moved away), then each return is an
        obstacle. The number of returns mapped."""
        T = np.asarray(T_odom_base, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise MapError("a floor scan's base pose must be a finite 4x4 transform")
        if not math.isfinite(scan.time_s):
            raise MapError(f"a floor scan's time must be finite, got {scan.time_s}")
        if not scan.rays:
            return 0
        origins = np.array([r.origin_xy_m for r in scan.rays], dtype=float)
        bearings = np.array([r.bearing_rad for r in scan.rays], dtype=float)
        ranges = np.array([min(r.range_m, LASER_RANGE_M) for r in scan.rays], dtype=float)
        if not (np.all(np.isfinite(origins)) and np.all(np.isfinite(bearings))):
            raise MapError("a floor scan's rays must be finite")
        T_base_odom = invert(T)
        kept = []
        for obstacle in self.obstacles:
            if obstacle.source not in FLOOR_SENSED or not _seen_through(
                apply(T_base_odom, np.array([*obstacle.point_odom_m, 0.0]))[:2],
                origins,
                bearings,
                ranges,
                self.settings.obstacle_merge_m,
            ):
                kept.append(obstacle)
        self.obstacles = kept
        returns = scan.points_base_xy()
        if returns:
            points = apply(T, np.array([[x, y, 0.0] for x, y in returns]))[:, :2]
            self._add_obstacles(list(points), "lasers", scan.time_s)
        return len(returns)

    # -- odometry, snapshots ----------------------------------------------------------------------------

    @_locked
    def reanchor(self, T_new_old: ArrayLike) -> None:
        """Move everything by an odometry correction (a 4x4 transform from the old odometry frame to the new)."""
        T = np.asarray(T_new_old, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise MapError("an odometry correction must be a finite 4x4 transform")
        R = T[:3, :3]
        for obj in self.objects.values():
            obj.point_odom_m = apply(T, obj.point_odom_m)
        self.obstacles = [
            MappedObstacle(apply(T, np.array([*o.point_odom_m, 0.0]))[:2], o.source, o.time_s) for o in self.obstacles
        ]
        if self.surface is not None:
            s = self.surface
            if s.edge_point_odom_m is not None and s.edge_direction_odom is not None:
                s.edge_point_odom_m = apply(T, s.edge_point_odom_m)
                s.edge_direction_odom = R @ s.edge_direction_odom
            if s.seen_min_xy_m is not None and s.seen_max_xy_m is not None:
                corners = np.array(
                    [
                        [x, y, s.height_m]
                        for x in (s.seen_min_xy_m[0], s.seen_max_xy_m[0])
                        for y in (s.seen_min_xy_m[1], s.seen_max_xy_m[1])
                    ]
                )
                moved = apply(T, corners)[:, :2]
                s.seen_min_xy_m, s.seen_max_xy_m = moved.min(axis=0), moved.max(axis=0)

    @_locked
    def snapshot(self) -> MapSnapshot:
        s = self.surface
        return MapSnapshot(
            time_s=self.time_s,
            objects=[
                MappedObjectRecord(
                    object_id=o.object_id,
                    label=o.label,
                    point_odom_m=_rounded(o.point_odom_m) or [],
                    uncertainty_m=round(o.uncertainty_m, 4),
                    first_seen_s=o.first_seen_s,
                    last_seen_s=o.last_seen_s,
                    score=round(o.score, 3),
                    looks=o.looks,
                    misses=o.misses,
                    is_target=o.is_target,
                )
                for o in sorted(self.objects.values(), key=lambda o: o.object_id)
            ],
            surface=None
            if s is None
            else MappedSurfaceRecord(
                height_m=round(s.height_m, 4),
                uncertainty_m=round(s.uncertainty_m, 4),
                edge_point_odom_m=_rounded(s.edge_point_odom_m),
                edge_direction_odom=_rounded(s.edge_direction_odom),
                seen_min_xy_m=_rounded(s.seen_min_xy_m),
                seen_max_xy_m=_rounded(s.seen_max_xy_m),
            ),
            obstacles=[
                MappedObstacleRecord(point_odom_m=_rounded(o.point_odom_m) or [], source=o.source, time_s=o.time_s)
                for o in self.obstacles
            ],
        )
