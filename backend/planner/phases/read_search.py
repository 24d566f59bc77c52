"""search, for a target named by the text printed on it: from afar its print is unreadable and its class seldom
confirmed (a carton stood on end is rarely a "Box" to the SSD), so at a table the robot lists what stands on it
(what breaks up the table top's colours, `support_objects`, and boxes of any class at a low score standing on
the table's box, placed on the support plane), goes to each in turn, nearest first, out across the table's side
nearest it (`read_stance`: where such things face and a hand reaches them from), and reads it with the bottom
camera; the object bearing the text starts the track."""

from __future__ import annotations

import math

import numpy as np

from backend.errors import DepthError, GeometryError
from backend.geometry.rays import intersect_plane
from backend.geometry.transforms import apply, invert, wrap_angle
from backend.mapping.routes import route_around
from backend.perception.depth import SupportPlaneDepth
from backend.perception.detection import Detection
from backend.perception.object_query import SUPPORT_LABELS
from backend.perception.support_objects import tops_of_tables
from backend.planner.context import PhaseContext
from backend.planner.perceiver import Sighting
from backend.planner.phases.common import base_move, careful_move, look_at, sight, triangulate, turn
from backend.planner.read_stance import read_stance, side_points, table_footprint
from robot_adapters.interface import CameraFrame

SAME_OBJECT_M = 0.08  # two places listed this near are one object
READ_TOGETHER_M = 0.2  # a close look at one place reads what stands this near it too
SMALL_SHARE = 0.1  # of the image: a box larger than this is no object a hand takes, or several


def read_at_table(ctx: PhaseContext) -> Sighting | None:
    """Read what stands on the table ahead: the close look that found the named object (the track now on it),
    or None when nothing listed bears the text."""
    names = ctx.perceiver.names
    assert names is not None
    places, top_points = objects_on_table(ctx)
    corners = table_footprint(np.array([p[:2] for p in top_points]).reshape(-1, 2))
    ctx.observe(
        {
            "read": {
                "objects_on_table": len(places),
                "table_footprint_odom_m": None if corners is None else np.round(corners, 3).tolist(),
            }
        }
    )
    visited: list[np.ndarray] = []
    for place in places:
        if len(visited) >= ctx.settings.grasp.max_read_visits:
            break
        if any(np.linalg.norm(place[:2] - v[:2]) < READ_TOGETHER_M for v in visited):
            continue
        ctx.check_time()
        visited.append(place)
        seen = read_close(ctx, place, corners)
        if seen is not None:
            return seen
    ctx.observe({"note": f"nothing on this table reads {names.text!r}"})
    return None


def objects_on_table(ctx: PhaseContext) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Where the objects on the table ahead stand (odometry frame), nearest first, from the top camera's looks
    across it at VGA (none set aside, none wider than a named object can be), and the points seen of its top."""
    g = ctx.settings.grasp
    names = ctx.perceiver.names
    assert names is not None and names.proposer is not None
    height = ctx.perceiver.table_height_m()
    plane = SupportPlaneDepth(height)
    found: list[np.ndarray] = []
    top_points: list[np.ndarray] = []
    for yaw in g.head_scan_yaws_rad:
        ctx.check_time()
        ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, g.head_scan_near_pitch_rad], g.head_move_s)
        frame = ctx.perceiver.capture("top", "vga")
        T = frame.base_odometry.T_odom_base()
        detections = names.proposer.detect(frame.image_rgb)
        tables = [d for d in detections if d.label.casefold() in SUPPORT_LABELS and d.score >= g.read_table_score_min]
        objects, outlines = tops_of_tables(frame.image_rgb, tables, ctx.settings.perception.table_top)
        for pixel in (px for outline in outlines for px in outline):
            try:
                point, _ = intersect_plane(frame.ray_base(pixel), (0.0, 0.0, height), (0.0, 0.0, 1.0))
            except GeometryError:
                continue
            top_points.append(apply(T, point))
        for box in [*objects, *_small_on(detections, tables, frame)]:
            try:
                point = plane.estimate(frame, box).point_base_m
            except DepthError:
                continue
            point_odom = apply(T, point)
            if names.is_set_aside(point_odom) or _wider_than_named(ctx, frame, box, point):
                continue
            if all(np.linalg.norm(point_odom[:2] - f[:2]) >= SAME_OBJECT_M for f in found):
                found.append(point_odom)
    here = invert(ctx.adapter.state().base_odometry.T_odom_base())
    return sorted(found, key=lambda p: float(np.linalg.norm(apply(here, p)[:2]))), top_points


def _small_on(detections: list[Detection], tables: list[Detection], frame: CameraFrame) -> list[Detection]:
    """The detector's small boxes, of any class but furniture, whose foot is on a table's box."""
    area = frame.image_rgb.shape[0] * frame.image_rgb.shape[1]
    return [
        d
        for d in detections
        if d.label.casefold() not in SUPPORT_LABELS
        and d.width_px * d.height_px <= SMALL_SHARE * area
        and any(t.contains(d.bottom_centre_px) for t in tables)
    ]


def _wider_than_named(ctx: PhaseContext, frame: CameraFrame, box: Detection, point_base: np.ndarray) -> bool:
    distance = float(np.linalg.norm(point_base - frame.T_base_camera[:3, 3]))
    return box.width_px * distance / frame.intrinsics.fx_px > ctx.settings.perception.text.widest_named_m


def go_to_read(ctx: PhaseContext, place_odom: np.ndarray, corners: np.ndarray | None) -> None:
    """To `read_look_distance_m` out from the place across the table's nearest side, round the table (its
    footprint as obstacles), facing the place; with no footprint, straight towards it."""
    g = ctx.settings.grasp

    def base_of(point_odom: np.ndarray) -> np.ndarray:
        return apply(invert(ctx.adapter.state().base_odometry.T_odom_base()), point_odom)

    if corners is None:
        point = base_of(place_odom)
        turn(ctx, math.atan2(point[1], point[0]))
        forward = float(math.hypot(*base_of(place_odom)[:2])) - g.read_look_distance_m
        careful_move(ctx, forward, 0.0, 0.0) if forward > 0.05 else base_move(ctx, forward, 0.0, 0.0)
        return
    stance_xy, facing = read_stance(corners, place_odom[:2], g.read_look_distance_m)
    stance = np.array([stance_xy[0], stance_xy[1], 0.0])
    T_base_odom = invert(ctx.adapter.state().base_odometry.T_odom_base())
    obstacles = np.array([apply(T_base_odom, np.array([p[0], p[1], 0.0]))[:2] for p in side_points(corners)])
    route = route_around(base_of(stance)[:2], obstacles, g.read_route_clearance_m)
    T_odom_base = ctx.adapter.state().base_odometry.T_odom_base()
    waypoints = [apply(T_odom_base, np.array([x, y, 0.0])) for x, y in route]
    for waypoint in waypoints[:-1]:
        p = base_of(waypoint)
        base_move(ctx, float(p[0]), float(p[1]), math.atan2(p[1], p[0]))
    p = base_of(stance)
    heading = wrap_angle(facing - ctx.adapter.state().base_odometry.theta_rad)
    careful_move(ctx, float(p[0]), float(p[1]), heading)


def read_close(ctx: PhaseContext, place_odom: np.ndarray, corners: np.ndarray | None) -> Sighting | None:
    """Go to read one object (and what stands beside it) with the bottom camera: the look that found the named
    object, measured, or None."""
    names = ctx.perceiver.names
    assert names is not None
    go_to_read(ctx, place_odom, corners)
    ctx.perceiver.reset_track()  # what is read here starts the track afresh
    look_at(ctx, "bottom", apply(invert(ctx.adapter.state().base_odometry.T_odom_base()), place_odom))
    seen = sight(ctx, "bottom", keep_as="search-read")
    if names.found_in_last_look and seen.estimate is None:  # one view did not measure it: a second, aside
        seen = triangulate(ctx, "bottom", seen, come_back=False, keep_as="search-read")
    ctx.observe({"read": {"place_odom_m": np.round(place_odom, 3).tolist(), "found": names.verified}})
    if seen.target is not None and seen.estimate is not None and names.verified:
        return seen
    return None
