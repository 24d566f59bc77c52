"""search: turn in steps, scanning with the head; no bottle confirmed but a table or an unconfirmed bottle in
sight: drive closer, look again; found: face it and triangulate it from two looks a sideways step apart."""

from __future__ import annotations

import math

import numpy as np

from backend.errors import GeometryError, PhaseFailure
from backend.geometry.rays import intersect_plane
from backend.geometry.transforms import apply, invert, wrap_angle
from backend.perception.detection import Detection
from backend.planner.context import PhaseContext
from backend.planner.grasp_geometry import aim_head
from backend.planner.perceiver import Sighting
from backend.planner.phases.common import base_move, look_at, sight, sweep, triangulate, turn
from backend.planner.phases.read_search import read_at_table
from backend.planner.records import FailureCause

MEASURED_LEAD = "measured object"  # a search lead: the target's class seen once with its distance, not confirmed again
SEEN_LEAD = "object"  # the target's class seen, not confirmed, its distance unknown


def run_search(ctx: PhaseContext) -> None:
    g = ctx.settings.grasp
    plan = ctx.plan
    plan.searches += 1
    if ctx.perceiver.operator_point_odom is not None:
        ctx.observe({"note": "the operator gave the target"})
        return
    ctx.perceiver.reset_track()
    if ctx.perceiver.clicked is not None:
        measure_clicked(ctx)
        return
    plan.hand = None
    plan.top_resolution = "qvga"
    plan.edge_normal_odom = plan.edge_point_odom = None
    drives = lost = 0
    first = look_where_last_mapped(ctx)
    while True:
        if first is not None:
            found, lead, first = first, None, None
        else:
            found, lead = scan_around(ctx, near=drives > 0)
        if found is not None:
            measured, latest = face_and_measure(ctx, found)
            if measured:
                break
            lost += 1
            if lost >= g.max_lost_in_search:
                raise PhaseFailure(FailureCause.LOST_TARGET, f"the {wanted(ctx)} vanished {lost} times when turned to")
            # Seen but not confirmed again: far away, most likely. It is ahead now: go closer, to where the
            # detector is sure, when the look measured how far it is.
            if latest.estimate is not None and latest.estimate.uncertainty_m <= g.lead_trust_m:
                odom = apply(latest.frame.base_odometry.T_odom_base(), latest.estimate.point_base_m)
                p = apply(invert(ctx.adapter.state().base_odometry.T_odom_base()), odom)  # the base may have stepped
                lead = (math.atan2(p[1], p[0]), math.hypot(p[0], p[1]), MEASURED_LEAD)
            else:
                lead = (0.0, lead_distance_m(latest, latest.target, g.unknown_lead_distance_m), SEEN_LEAD)
        if lead is None or drives >= g.max_table_approaches:
            what = f"no {wanted(ctx)} confirmed in a full turn"
            what += "" if lead is not None else ", and no table or lead seen"
            raise PhaseFailure(FailureCause.NOT_FOUND, what)
        drives += 1
        plan.table_approaches += 1
        plan.top_resolution = g.near_search_resolution
        bearing, distance, kind = lead
        end_distance = g.table_look_distance_m if kind == "table" else g.bottle_look_distance_m
        travel = min(max(distance - end_distance, 0.0), g.lead_max_travel_m)
        ctx.observe({"lead": {"kind": kind, "bearing_rad": round(bearing, 3), "distance_m": round(distance, 3)}})
        base_move(ctx, travel * math.cos(bearing), travel * math.sin(bearing), bearing, timeout_s=30.0)
        if kind == "table" and ctx.perceiver.names is not None and read_at_table(ctx):
            break  # the bottom camera read the name on it, and measured it
    point = ctx.target()
    turn(ctx, math.atan2(point[1], point[0]))
    ctx.observe({"target_base_m": [round(float(v), 4) for v in ctx.target()]})


def wanted(ctx: PhaseContext) -> str:
    """What the session fetches, as messages name it: its class, and the text on it where one was asked for."""
    if ctx.perceiver.clicked is not None:
        return "clicked object"
    names = ctx.perceiver.names
    label = ctx.perceiver.look.target_label
    return label if names is None else f"{label} that says {names.text!r}"


def measure_clicked(ctx: PhaseContext) -> None:
    """The operator clicked an object no class covers, in view: find it again where it was clicked (or, after
    the target was lost, where the map last had it), face it and measure it from two looks."""
    ctx.plan.hand = None
    ctx.plan.edge_normal_odom = ctx.plan.edge_point_odom = None
    camera = ctx.perceiver.clicked_camera
    found = look_where_last_mapped(ctx) or sight(ctx, camera)
    if found.target is None:
        raise PhaseFailure(FailureCause.NOT_FOUND, "the clicked object is not where it was clicked: click it again")
    measured, _ = face_and_measure(ctx, found)
    if not measured:
        raise PhaseFailure(FailureCause.LOST_TARGET, "the clicked object was lost when the robot turned to it")
    point = ctx.target()
    turn(ctx, math.atan2(point[1], point[0]))
    ctx.observe({"target_base_m": [round(float(v), 4) for v in ctx.target()]})


def look_where_last_mapped(ctx: PhaseContext) -> Sighting | None:
    """Where the map last had the target (a search after the target was lost): turn and look there first."""
    mapped = ctx.perceiver.world_map.target
    if mapped is None:
        return None
    point_odom = mapped.point_odom_m
    here = apply(invert(ctx.adapter.state().base_odometry.T_odom_base()), point_odom)
    ctx.observe({"note": f"looking first where the map last saw the target: {np.round(here, 2).tolist()} m"})
    turn(ctx, math.atan2(here[1], here[0]))
    look_at(ctx, "top", apply(invert(ctx.adapter.state().base_odometry.T_odom_base()), point_odom))
    seen = sight(ctx, "top")
    return seen if seen.target is not None else None


def face_and_measure(ctx: PhaseContext, found: Sighting) -> tuple[bool, Sighting]:
    """Turn the base to the bottle just seen, find it again, and measure it from two looks: whether that
    worked, and the latest look that saw the bottle (`found` itself when the turn lost it)."""
    assert found.target is not None
    # Along the box centre's ray; the distance matters little.
    point = found.frame.point_base(found.target.centre_px, 2.0)
    bearing = math.atan2(point[1], point[0])
    turn(ctx, bearing)
    c, s_ = math.cos(-bearing), math.sin(-bearing)
    turned = np.array([c * point[0] - s_ * point[1], s_ * point[0] + c * point[1], point[2]])
    yaw, pitch = aim_head(ctx.model, ctx.adapter.state().joints_rad, "top", turned)
    first = sweep(ctx, "top", yaw, pitch)
    if first is None:
        ctx.observe({"note": f"the {wanted(ctx)} was not there after turning to it"})
        return False, found
    second = triangulate(ctx, "top", first, come_back=False, keep_as="search")
    if second.target is None:
        return False, first
    return ctx.perceiver.target_in_base() is not None, second


def scan_around(ctx: PhaseContext, near: bool = False) -> tuple[Sighting | None, tuple[float, float, str] | None]:
    """A full turn in steps with a head scan at each: the first confirmed bottle, else the best lead.

    A lead is an unconfirmed bottle (best score), else the best table, as (bearing, distance, kind) in
    the base frame at the end of the scan; an unconfirmed bottle's distance is the table's behind it, if
    one was seen in that direction.
    """
    g = ctx.settings.grasp
    stops = max(1, math.ceil(2 * math.pi / g.rotation_step_rad - 1e-6))
    tables: list[tuple[float, np.ndarray]] = []  # score, floor point in odometry
    bottles: list[tuple[float, np.ndarray]] = []  # score, a point 2 m along the ray, in odometry
    for stop in range(stops):
        if stop:
            turn(ctx, g.rotation_step_rad)
        # After driving up to a lead, the first stop also looks down: a table close by fills the lower view.
        pitches = (
            (g.head_scan_pitch_rad, g.head_scan_near_pitch_rad) if near and stop == 0 else (g.head_scan_pitch_rad,)
        )
        for yaw, pitch in ((y, p) for p in pitches for y in g.head_scan_yaws_rad):
            ctx.check_time()
            ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], g.head_move_s)
            seen = sight(ctx, "top")
            if seen.target is not None:
                return seen, None
            for table in ctx.perceiver.tables(seen):
                point = floor_point_odom(seen, table)
                if point is not None:
                    tables.append((table.score, point))
            for candidate in ctx.perceiver.candidates(seen):
                bottles.append((candidate.score, ray_point_odom(seen, candidate, 2.0)))
    T_base_odom = invert(ctx.adapter.state().base_odometry.T_odom_base())

    def polar(point_odom: np.ndarray) -> tuple[float, float]:
        p = apply(T_base_odom, point_odom)
        return math.atan2(p[1], p[0]), float(math.hypot(p[0], p[1]))

    # A target named by its print is read at a table, where such things are kept: a table leads before the class's
    # unconfirmed boxes (to the SSD, cabinets and shipping boxes are Boxes too).
    if bottles and not (tables and ctx.perceiver.names is not None):
        bearing, distance = polar(max(bottles, key=lambda b: b[0])[1])
        behind = [polar(point) for _, point in tables if abs(wrap_angle(polar(point)[0] - bearing)) < 0.3]
        return None, (bearing, min((d for _, d in behind), default=distance), SEEN_LEAD)
    if tables:
        bearing, distance = polar(max(tables, key=lambda t: t[0])[1])
        return None, (bearing, distance, "table")
    return None, None


def lead_distance_m(seen: Sighting, box: Detection, unknown_m: float) -> float:
    """How far an unconfirmed bottle is: to the table it stands on, if a table box holds its foot; else a guess,
    `unknown_m`."""
    foot = box.bottom_centre_px
    for table in seen.look.detections:
        if table.label.casefold() in ("table", "desk") and table.contains(foot):
            point = floor_point_odom(seen, table)
            if point is not None:
                p = apply(invert(seen.frame.base_odometry.T_odom_base()), point)
                return float(math.hypot(p[0], p[1]))
    return unknown_m


def ray_point_odom(seen: Sighting, box: Detection, distance_m: float) -> np.ndarray:
    """The point `distance_m` along the ray through the box's centre, in the odometry frame."""
    return apply(seen.frame.base_odometry.T_odom_base(), seen.frame.point_base(box.centre_px, distance_m))


def floor_point_odom(seen: Sighting, box: Detection) -> np.ndarray | None:
    """Where the box's bottom centre meets the floor, in the odometry frame (a table's legs stand there)."""
    frame = seen.frame
    try:
        point, _ = intersect_plane(frame.ray_base(box.bottom_centre_px), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    except GeometryError:
        return None
    return apply(frame.base_odometry.T_odom_base(), point)
