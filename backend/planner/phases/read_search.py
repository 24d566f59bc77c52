"""search, for a target named by the text printed on it: from afar its print is unreadable and its class seldom
confirmed (a carton stood on end is rarely a "Box" to the SSD), so at a table the robot lists what stands on it
(what breaks up the table top's colours, `support_objects`, and boxes of any class at a low score standing on
the table's box, placed on the support plane), goes up to each in turn, nearest first, and reads it with the
bottom camera; the object bearing the text starts the track."""

from __future__ import annotations

import math

import numpy as np

from backend.errors import DepthError
from backend.geometry.transforms import apply, invert
from backend.perception.depth import SupportPlaneDepth
from backend.perception.detection import Detection
from backend.perception.object_query import SUPPORT_LABELS
from backend.perception.support_objects import objects_on_tables
from backend.planner.context import PhaseContext
from backend.planner.perceiver import Sighting
from backend.planner.phases.common import base_move, careful_move, look_at, sight, triangulate, turn
from robot_adapters.interface import CameraFrame

SAME_OBJECT_M = 0.08  # two places listed this near are one object
READ_TOGETHER_M = 0.2  # a close look at one place reads what stands this near it too
SMALL_SHARE = 0.1  # of the image: a box larger than this is no object a hand takes, or several


def read_at_table(ctx: PhaseContext) -> Sighting | None:
    """Read what stands on the table ahead: the close look that found the named object (the track now on it),
    or None when nothing listed bears the text."""
    names = ctx.perceiver.names
    assert names is not None
    places = objects_on_table(ctx)
    ctx.observe({"read": {"objects_on_table": len(places)}})
    visited: list[np.ndarray] = []
    for place in places:
        if len(visited) >= ctx.settings.grasp.max_read_visits:
            break
        if any(np.linalg.norm(place[:2] - v[:2]) < READ_TOGETHER_M for v in visited):
            continue
        ctx.check_time()
        visited.append(place)
        seen = read_close(ctx, place)
        if seen is not None:
            return seen
    ctx.observe({"note": f"nothing on this table reads {names.text!r}"})
    return None


def objects_on_table(ctx: PhaseContext) -> list[np.ndarray]:
    """Where the objects on the table ahead stand (odometry frame), nearest first, from the top camera's looks
    across it at VGA; none set aside, none wider than a named object can be."""
    g = ctx.settings.grasp
    names = ctx.perceiver.names
    assert names is not None and names.proposer is not None
    plane = SupportPlaneDepth(ctx.perceiver.table_height_m())
    found: list[np.ndarray] = []
    for yaw in g.head_scan_yaws_rad:
        ctx.check_time()
        ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, g.head_scan_near_pitch_rad], g.head_move_s)
        frame = ctx.perceiver.capture("top", "vga")
        detections = names.proposer.detect(frame.image_rgb)
        tables = [d for d in detections if d.label.casefold() in SUPPORT_LABELS and d.score >= g.read_table_score_min]
        for box in [*objects_on_tables(frame.image_rgb, tables), *_small_on(detections, tables, frame)]:
            try:
                point = plane.estimate(frame, box).point_base_m
            except DepthError:
                continue
            point_odom = apply(frame.base_odometry.T_odom_base(), point)
            if names.is_set_aside(point_odom) or _wider_than_named(ctx, frame, box, point):
                continue
            if all(np.linalg.norm(point_odom[:2] - f[:2]) >= SAME_OBJECT_M for f in found):
                found.append(point_odom)
    here = invert(ctx.adapter.state().base_odometry.T_odom_base())
    return sorted(found, key=lambda p: float(np.linalg.norm(apply(here, p)[:2])))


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


def read_close(ctx: PhaseContext, place_odom: np.ndarray) -> Sighting | None:
    """Go up to one object, facing it, `read_look_distance_m` off, and read it (and what stands beside it) with the
    bottom camera: the look that found the named object, measured, or None."""
    g = ctx.settings.grasp
    names = ctx.perceiver.names
    assert names is not None

    def here(point_odom: np.ndarray) -> np.ndarray:
        return apply(invert(ctx.adapter.state().base_odometry.T_odom_base()), point_odom)

    point = here(place_odom)
    turn(ctx, math.atan2(point[1], point[0]))
    point = here(place_odom)
    forward = float(math.hypot(point[0], point[1])) - g.read_look_distance_m
    if forward > 0.05:
        careful_move(ctx, forward, 0.0, 0.0)  # the security distance stops it short of the table if need be
    elif forward < -0.05:
        base_move(ctx, forward, 0.0, 0.0)  # too close for the bottom camera to see it whole: back off
    ctx.perceiver.reset_track()  # what is read here starts the track afresh
    look_at(ctx, "bottom", here(place_odom))
    seen = sight(ctx, "bottom", keep_as="search-read")
    if names.found_in_last_look and seen.estimate is None:  # one view did not measure it: a second, aside
        seen = triangulate(ctx, "bottom", seen, come_back=False, keep_as="search-read")
    ctx.observe({"read": {"place_odom_m": np.round(place_odom, 3).tolist(), "found": names.verified}})
    if seen.target is not None and seen.estimate is not None and names.verified:
        return seen
    return None
