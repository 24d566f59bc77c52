"""The grasp phases, each a function of the phase context: it returns when the phase succeeded, or raises
`PhaseFailure` with the cause.

search   turn in steps, scanning with the head; no bottle confirmed but a table or an unconfirmed bottle in
         sight: drive closer, look again; found: face it and triangulate it from two looks a sideways
         step apart.
approach the top camera steers the base to a stand-off in front of the target, a look after each leg.
refine   the bottom camera, two looks a sideways step apart (then back), measures the target (its looks
         replace the top camera's); small base moves until it sits within max_error of the ideal grasp
         point for the chosen hand.
reach    preliminary arm posture (tucked), whole-body IK (arm, hip, knee; the base stays still) to a
         pre-grasp point, the grasp point and a lift point: the preview; approved, the arm goes to the grasp.
grasp    close the hand.
verify   a hand that closed on nothing is nearly shut: the grasp missed.
lift     raise the object, wait, check the hand again: it dropped, or it is held.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from backend.errors import EdgeNotFound, GeometryError, MapError, PhaseFailure
from backend.geometry.rays import intersect_plane
from backend.geometry.transforms import apply, invert, planar_between, wrap_angle
from backend.kinematics.balance import com_with_load, quasi_static_duration_s
from backend.kinematics.ik_problem import SIDE_GRASP, FullOrientation, IkRequest, IkResult, preliminary_posture
from backend.mapping.routes import route_around
from backend.mapping.world_map import FLOOR_SENSED
from backend.pepper import ARMS, LEG_JOINTS
from backend.perception.detection import Detection
from backend.perception.support_edge import SupportEdge, find_support_edge
from backend.planner.context import GraspPlan, PhaseContext, ReachPlan
from backend.planner.convergence import ConvergenceWatch, RefineGoal
from backend.planner.grasp_geometry import (
    STANDOFF_REACHED_M,
    aim_head,
    choose_hand,
    move_placing_target,
    move_towards,
    stance_for,
)
from backend.planner.perceiver import Sighting
from backend.planner.records import FailureCause, Phase
from robot_adapters.interface import CameraFrame

HEAD_MOVE_S = 0.35
MAP_SURFACE_REACH_M = 1.5  # edge ends further than this from the target are not the table's seen extent
MEASURED_BOTTLE = "measured bottle"  # a search lead: a bottle seen once with its distance, not confirmed again
LEAD_TRUST_M = 0.2  # a lead's measured distance counts when this certain (one look on an assumed plane is not)
MAX_STANCE_CLOSER_M = 0.12  # a balance-limited reach brings the stance at most this much closer, over attempts
UNREACHABLE_RESIDUAL_M = 0.05  # an IK this far off is a target out of reach, not a solver failure
GRASP_BELOW_MID_HEIGHT_M = 0.02  # grasp the body a little below the middle the estimators report
SETTLE_AFTER_LIFT_S = 0.5  # a slipping object shows itself in this time
TURN_BACK_OFF_M = 0.2  # a turn refused by collision protection is tried again this far away
ORBIT_BACK_OFF_M = 0.2  # out from the table before walking round the target
SLIDE_BACK_OFF_M = 0.3  # a shut way in: back off this far from what stopped the base...
SLIDE_STEP_M = 0.45  # ...and step this far sideways (times the attempt) away from it
SLIDE_DEAD_AHEAD_M = 0.03  # an obstacle this close to dead ahead: alternate the sides instead
BESIDE_M = 0.1  # an obstacle this far to one side of the base centre is beside it, not ahead
MAX_APPROACH_DETOURS = 3  # walks round the target when furniture shuts the way in, before giving up
UNKNOWN_LEAD_DISTANCE_M = 2.0  # an unconfirmed bottle with no table under it: assume this far
MAX_LOST_IN_SEARCH = 3  # a bottle confirmed, then not found again when faced, this often: it is not there


# -- shared moves ------------------------------------------------------------------


def careful_move(ctx: PhaseContext, x_m: float, y_m: float, theta_rad: float, timeout_s: float = 30.0):
    """A base move near furniture. Stopped short by the base's security distance (NAOqi's MoveFailed),
    the rest goes again slowly: the zone shrinks with speed, down to its tangential 0.1 m."""
    sent = ctx.adapter.move_to(x_m, y_m, theta_rad, timeout_s=timeout_s)
    failed = [e for e in getattr(ctx.adapter, "last_reflexes", ()) if e.kind == "MoveFailed"]
    if not sent.blocked_by_obstacle or not failed:
        return sent
    a = sent.achieved
    rest = planar_between((a.x_m, a.y_m, a.theta_rad), (x_m, y_m, theta_rad))
    speed = ctx.settings.grasp.final_approach_speed_mps
    ctx.observe(
        {
            "note": f"the base's security distance stopped the move: the last {math.hypot(*rest[:2]) * 100:.0f} cm "
            f"at {speed} m/s",
            "obstacle_base_m": [round(v, 3) for v in failed[-1].obstacle_xyz],
        }
    )
    return ctx.adapter.move_to(*rest, timeout_s=timeout_s, speed_mps=speed)


def turn(ctx: PhaseContext, angle_rad: float) -> None:
    """Turn the base in place; when collision protection refuses (a leg or a wall by a wheel), step away
    (back, else sideways) and finish the turn there."""
    sent = ctx.adapter.move_to(0.0, 0.0, angle_rad)
    if not sent.blocked_by_obstacle:
        return
    left = wrap_angle(angle_rad - sent.achieved.theta_rad)
    for dx, dy in ((-TURN_BACK_OFF_M, 0.0), (0.0, TURN_BACK_OFF_M), (0.0, -TURN_BACK_OFF_M)):
        step = ctx.adapter.move_to(dx, dy, 0.0)
        if step.blocked_by_obstacle:
            continue
        again = ctx.adapter.move_to(0.0, 0.0, left)
        if not again.blocked_by_obstacle:
            return
        left = wrap_angle(left - again.achieved.theta_rad)
    ctx.observe({"note": f"the base could not turn the last {math.degrees(left):.0f} deg: something is in the way"})


def look_at(ctx: PhaseContext, camera: str, point_base: np.ndarray) -> None:
    yaw, pitch = aim_head(ctx.model, ctx.adapter.state().joints_rad, camera, point_base)
    ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], HEAD_MOVE_S)


def sight(ctx: PhaseContext, camera: str, keep_as: str | None = None) -> Sighting:
    seen = ctx.perceiver.sight(camera)
    ctx.observe({"look": seen.record()})
    ctx.plan.last_sighting = seen
    if keep_as is not None:
        ctx.keep_frame(keep_as, seen.frame)
    return seen


def side_step_m(ctx: PhaseContext, distance_m: float) -> float:
    p = ctx.settings.perception
    return min(max(p.baseline_per_range * distance_m, p.baseline_min_m), p.baseline_max_m)


def triangulate(ctx: PhaseContext, camera: str, first: Sighting, come_back: bool, keep_as: str) -> Sighting:
    """A second look a sideways step from the first (the step grows with range), aimed at the target again;
    back again if asked. The step goes to the side that brings the target towards the image centre.
    """
    guess = first.estimate.distance_m if first.estimate is not None else 1.5
    step = side_step_m(ctx, min(guess, 3.0))
    u = first.target.centre_px[0] if first.target is not None else first.frame.image_rgb.shape[1] / 2
    direction = -1.0 if u > first.frame.image_rgb.shape[1] / 2 else 1.0
    move = careful_move(ctx, 0.0, direction * step, 0.0)
    if move.blocked_by_obstacle:  # something on that side: the other side instead
        ctx.adapter.move_to(-move.achieved.x_m, -move.achieved.y_m, 0.0)
        move = careful_move(ctx, 0.0, -direction * step, 0.0)
    # Aimed again from here: a step of 0.2 m at half a metre puts the target at the bottom camera's edge,
    # where it can drop out of view and leave only a look-alike in it.
    look_at(ctx, camera, ctx.target())
    second = sight(ctx, camera, keep_as)
    if second.target is None and first.target is not None:
        # Look where the first look's ray was, from here (at its distance guess).
        seen_at = first.frame.point_base(first.target.centre_px, guess)
        here = np.array([seen_at[0] - move.achieved.x_m, seen_at[1] - move.achieved.y_m, seen_at[2]])
        yaw, pitch = aim_head(ctx.model, ctx.adapter.state().joints_rad, camera, here)
        second = sweep(ctx, camera, yaw, pitch) or second
    if come_back:
        ctx.adapter.move_to(-move.achieved.x_m, -move.achieved.y_m, 0.0)
    return second


def measured_look(ctx: PhaseContext, camera: str, come_back: bool, keep_as: str) -> Sighting:
    """Aim at the target, look, and triangulate it; lost_target when it is not seen."""
    look_at(ctx, camera, ctx.target())
    first = sight(ctx, camera)
    if first.target is None:
        first = rescan(ctx, camera)
    second = triangulate(ctx, camera, first, come_back, keep_as)
    if second.target is None or second.estimate is None:
        raise PhaseFailure(
            FailureCause.LOST_TARGET, f"the {camera} camera lost the target on its second look ({second.depth_error})"
        )
    return second


def rescan(ctx: PhaseContext, camera: str) -> Sighting:
    """The target is not where the track says: small head sweeps around it before giving up."""
    point = ctx.target()
    yaw, pitch = aim_head(ctx.model, ctx.adapter.state().joints_rad, camera, point)
    for dyaw, dpitch in ((0.25, 0.0), (-0.25, 0.0), (0.0, 0.2), (0.0, -0.2)):
        ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw + dyaw, pitch + dpitch], HEAD_MOVE_S)
        seen = sight(ctx, camera)
        if seen.target is not None:
            return seen
    raise PhaseFailure(FailureCause.LOST_TARGET, f"the {camera} camera no longer sees the target")


# -- search ------------------------------------------------------------------------


def run_search(ctx: PhaseContext) -> None:
    g = ctx.settings.grasp
    plan = ctx.plan
    plan.searches += 1
    if ctx.perceiver.operator_point_odom is not None:
        ctx.observe({"note": "the operator gave the target"})
        return
    ctx.perceiver.reset_track()
    plan.hand = None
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
            if lost >= MAX_LOST_IN_SEARCH:
                raise PhaseFailure(FailureCause.LOST_TARGET, f"the bottle vanished {lost} times when turned to")
            # Seen but not confirmed again: far away, most likely. It is ahead now: go closer, to where the
            # detector is sure, when the look measured how far it is.
            if latest.estimate is not None and latest.estimate.uncertainty_m <= LEAD_TRUST_M:
                odom = apply(latest.frame.base_odometry.T_odom_base(), latest.estimate.point_base_m)
                p = apply(invert(ctx.adapter.state().base_odometry.T_odom_base()), odom)  # the base may have stepped
                lead = (math.atan2(p[1], p[0]), math.hypot(p[0], p[1]), MEASURED_BOTTLE)
            else:
                lead = (0.0, lead_distance_m(latest, latest.target), "bottle")
        if lead is None or drives >= g.max_table_approaches:
            what = "no bottle confirmed in a full turn" + ("" if lead is not None else ", and no table or lead seen")
            raise PhaseFailure(FailureCause.NOT_FOUND, what)
        drives += 1
        plan.table_approaches += 1
        bearing, distance, kind = lead
        end_distance = g.table_look_distance_m if kind == "table" else g.bottle_look_distance_m
        travel = min(max(distance - end_distance, 0.0), g.lead_max_travel_m)
        ctx.observe({"lead": {"kind": kind, "bearing_rad": round(bearing, 3), "distance_m": round(distance, 3)}})
        ctx.adapter.move_to(travel * math.cos(bearing), travel * math.sin(bearing), bearing, timeout_s=30.0)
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
        ctx.observe({"note": "the bottle was not there after turning to it"})
        return False, found
    second = triangulate(ctx, "top", first, come_back=False, keep_as="search")
    if second.target is None:
        return False, first
    return ctx.perceiver.target_in_base() is not None, second


def sweep(ctx: PhaseContext, camera: str, yaw: float, pitch: float) -> Sighting | None:
    """Look at (yaw, pitch), then a little around it, until the target is confirmed."""
    for dyaw, dpitch in ((0.0, 0.0), (0.12, 0.0), (-0.12, 0.0), (0.0, 0.12), (0.0, -0.12)):
        ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw + dyaw, pitch + dpitch], HEAD_MOVE_S)
        seen = sight(ctx, camera)
        if seen.target is not None:
            return seen
    return None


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
            ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], HEAD_MOVE_S)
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

    if bottles:
        bearing, distance = polar(max(bottles, key=lambda b: b[0])[1])
        behind = [polar(point) for _, point in tables if abs(wrap_angle(polar(point)[0] - bearing)) < 0.3]
        return None, (bearing, min((d for _, d in behind), default=distance), "bottle")
    if tables:
        bearing, distance = polar(max(tables, key=lambda t: t[0])[1])
        return None, (bearing, distance, "table")
    return None, None


def lead_distance_m(seen: Sighting, box: Detection) -> float:
    """How far an unconfirmed bottle is: to the table it stands on, if a table box holds its foot; else a guess."""
    foot = box.bottom_centre_px
    for table in seen.look.detections:
        if table.label.casefold() in ("table", "desk") and table.contains(foot):
            point = floor_point_odom(seen, table)
            if point is not None:
                p = apply(invert(seen.frame.base_odometry.T_odom_base()), point)
                return float(math.hypot(p[0], p[1]))
    return UNKNOWN_LEAD_DISTANCE_M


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


# -- approach and refine ---------------------------------------------------------------


def run_approach(ctx: PhaseContext) -> None:
    approach_legs(ctx)


def approach_legs(ctx: PhaseContext, max_detours: int = MAX_APPROACH_DETOURS) -> None:
    """Legs towards the stand-off, a top-camera look after each, until the target is that close."""
    g = ctx.settings.grasp
    ctx.plan.blocked_at_table = False
    detours = 0
    for _leg in range(12):
        ctx.check_time()
        target = ctx.target()
        distance = math.hypot(target[0], target[1])
        if distance <= g.approach_standoff_m + STANDOFF_REACHED_M:
            break
        move = move_towards(target, g.approach_standoff_m, g.approach_step_m)
        # The route runs to the stand-off itself, whose neighbours (the table's legs) are the refine's concern.
        stand_off = move_towards(target, g.approach_standoff_m, math.inf)
        route = planned_route(ctx, (stand_off.x_m, stand_off.y_m))
        if len(route) > 1:  # a mapped obstacle on the straight way: a leg to the side of it, facing the target
            wx, wy = route[0]
            ctx.observe(
                {
                    "note": "an obstacle on the map lies on the way in: round it",
                    "waypoint_base_m": [round(wx, 3), round(wy, 3)],
                }
            )
            sent = careful_move(ctx, wx, wy, math.atan2(target[1] - wy, target[0] - wx))
        else:
            sent = careful_move(ctx, move.x_m, move.y_m, move.theta_rad)
        if sent.blocked_by_obstacle:
            ctx.plan.blocked_at_table = True
            ctx.observe({"note": "the base stopped at an obstacle on the way in"})
            left = math.hypot(*ctx.target()[:2])
            if left <= g.refine_range_m or detours >= max_detours:
                break
            # Furniture (a table's legs) stops the base far short of the target: the way in from this side
            # is shut. Step back and slide clear of what stopped it (the side away from it, as MoveFailed
            # placed it), further each time; with no position reported, walk round the target instead.
            detours += 1
            slide_clear(ctx, detours) or orbit(
                ctx, ctx.target(), g.orbit_step_rad * 2 * detours * (1 if detours % 2 else -1)
            )
            look_at(ctx, "top", ctx.target())
            if sight(ctx, "top").target is None:
                rescan(ctx, "top")
            continue
        look_at(ctx, "top", ctx.target())
        seen = sight(ctx, "top")
        if seen.target is None:
            rescan(ctx, "top")
    else:
        raise PhaseFailure(FailureCause.TIMEOUT, "the stand-off was not reached in 12 legs")
    target = ctx.target()
    turn(ctx, math.atan2(target[1], target[0]))
    ctx.observe({"target_base_m": [round(float(v), 4) for v in ctx.target()]})


def planned_route(ctx: PhaseContext, goal_base_xy: tuple[float, float]) -> list[tuple[float, float]]:
    """The way to a goal in the base frame around what the floor sensors put on the map (`mapping/routes`)."""
    floor = [o.point_odom_m for o in ctx.perceiver.world_map.snapshot().obstacles if o.source in FLOOR_SENSED]
    if not floor:
        return [goal_base_xy]
    T_base_odom = invert(ctx.adapter.state().base_odometry.T_odom_base())
    points = apply(T_base_odom, np.array([[x, y, 0.0] for x, y in floor]))[:, :2]
    return route_around(goal_base_xy, points, ctx.settings.grasp.route_clearance_m)


def run_refine(ctx: PhaseContext) -> None:
    g = ctx.settings.grasp
    plan = ctx.plan
    plan.hand = plan.hand or choose_hand(ctx.target(), g.hand)  # a recovery may have chosen the other one
    position_error = heading_error = math.inf
    watch = ConvergenceWatch(g.refine_min_progress_m, g.refine_min_progress_rad, g.refine_stall_looks)
    looks, switched = 0, False
    for iteration in range(g.max_refine_iterations):
        ctx.check_time()
        looks = iteration + 1
        if math.hypot(*ctx.target()[:2]) > g.refine_range_m:  # the refined target is further than thought
            ctx.observe({"note": "the target is beyond the bottom camera's range: approaching again"})
            approach_legs(ctx, max_detours=1 if iteration == 0 else 0)  # the refine's own walks round do the rest
        seen = measured_look(ctx, "bottom", come_back=True, keep_as=f"refine-{iteration}")
        update_edge(ctx, seen)
        target = ctx.target()
        ideal, facing, normal = grasp_stance(ctx, target)
        position_error = float(np.linalg.norm(target[:2] - ideal))
        heading_error = abs(facing) if facing is not None else 0.0
        ctx.observe(
            {
                "iteration": iteration,
                "target_base_m": target.round(4).tolist(),
                "ideal_base_m": ideal.round(4).tolist(),
                "error_m": round(position_error, 4),
                "heading_error_rad": round(heading_error, 4),
            }
        )
        if position_error <= g.max_error_m and heading_error <= g.max_heading_error_rad:
            return
        # Closed loop on what each look measures: go on while the looks converge on the stance.
        if watch.update(refine_goal(ctx), position_error, heading_error):
            ctx.observe({"note": f"the refine stopped converging after {looks} looks"})
            break
        move = move_placing_target(target, ideal, facing)
        if move.distance_m > g.via_point_m or abs(move.theta_rad) > g.max_heading_error_rad * 3:
            # Out from the table first, then to a point square in front of the stance, then straight in:
            # a slanted path along the table would meet its legs.
            back = g.via_point_m
            out = back * (normal if normal is not None else np.array([-1.0, 0.0]))
            pre = np.array([move.x_m - back * math.cos(move.theta_rad), move.y_m - back * math.sin(move.theta_rad)])
            ctx.adapter.move_to(float(out[0]), float(out[1]), 0.0)
            ctx.adapter.move_to(float(pre[0] - out[0]), float(pre[1] - out[1]), move.theta_rad)
            sent = careful_move(ctx, back, 0.0, 0.0)
        else:
            sent = careful_move(ctx, move.x_m, move.y_m, move.theta_rad)
        if sent.blocked_by_obstacle and not switched and g.switch_hand_when_blocked and furniture_beside_stance(ctx):
            # A table leg where the base must stand for this hand: the other hand's stance is on the other
            # side of the target, away from it.
            switched, plan.hand = True, "left" if plan.hand == "right" else "right"
            ctx.observe({"note": f"furniture beside the grasp stance: the {plan.hand} hand instead"})
        elif sent.blocked_by_obstacle and plan.edge_normal_odom is None:
            # Blocked, and no table edge to square up to (a pale table on a pale floor, seen from its
            # corner): walk round the target to another side and look again from there.
            orbit(ctx, target, g.orbit_step_rad * (1 if iteration % 2 == 0 else -2))
        plan.blocked_at_table = sent.blocked_by_obstacle
    if position_error <= g.refine_accept_m and reach_is_feasible(ctx):
        # Not at the stance, but close, and the arm reaches the target from here: good enough to grasp.
        ctx.observe(
            {
                "note": f"{position_error * 100:.1f} cm from the stance after {looks} looks; "
                "the IK reaches the target from here"
            }
        )
        return
    raise PhaseFailure(
        FailureCause.UNREACHABLE,
        f"the target is still {position_error * 100:.1f} cm and {math.degrees(heading_error):.0f} deg from the grasp "
        f"stance after {looks} looks",
    )


def slide_clear(ctx: PhaseContext, attempt: int) -> bool:
    """Back off, then step sideways away from the obstacle the last move was stopped at; False if no
    MoveFailed said where it is."""
    failed = [e for e in getattr(ctx.adapter, "last_reflexes", ()) if e.kind == "MoveFailed"]
    if not failed:
        return False
    y = failed[-1].obstacle_xyz[1]
    side = -math.copysign(1.0, y) if abs(y) >= SLIDE_DEAD_AHEAD_M else (1.0 if attempt % 2 else -1.0)
    ctx.adapter.move_to(-SLIDE_BACK_OFF_M, 0.0, 0.0)
    careful_move(ctx, 0.0, side * SLIDE_STEP_M * attempt, 0.0)
    ctx.observe(
        {"note": f"stepped {SLIDE_STEP_M * attempt:.2f} m to the {'left' if side > 0 else 'right'}, clear of it"}
    )
    return True


def furniture_beside_stance(ctx: PhaseContext) -> bool:
    """Did the security distance stop the base at an obstacle on the side its stance lies, away from the hand?
    (The right hand's stance is left of the target.)"""
    failed = [e for e in getattr(ctx.adapter, "last_reflexes", ()) if e.kind == "MoveFailed"]
    if not failed:
        return False
    y = failed[-1].obstacle_xyz[1]
    if abs(y) < BESIDE_M:  # dead ahead: the other hand's stance is no further from it
        return False
    return y > 0.0 if ctx.plan.hand == "right" else y < 0.0


def orbit(ctx: PhaseContext, target: np.ndarray, angle_rad: float) -> None:
    """Back out, then circle the target by `angle_rad` at the same distance, still facing it."""
    ctx.adapter.move_to(-ORBIT_BACK_OFF_M, 0.0, 0.0)
    t = np.array([target[0] + ORBIT_BACK_OFF_M, target[1]])
    c, s_ = math.cos(angle_rad), math.sin(angle_rad)
    origin = t - np.array([[c, -s_], [s_, c]]) @ t
    ctx.adapter.move_to(float(origin[0]), float(origin[1]), angle_rad)
    ctx.observe({"note": f"walked {math.degrees(angle_rad):.0f} deg round the target to see its table's edge"})


def reach_is_feasible(ctx: PhaseContext) -> bool:
    try:
        plan_reach(ctx)
    except PhaseFailure:
        return False
    return True


def refine_goal(ctx: PhaseContext) -> RefineGoal:
    """What the grasp stance is defined by now: the hand, and the measured edge's direction."""
    normal = ctx.plan.edge_normal_odom
    heading = None if normal is None else float(math.atan2(normal[1], normal[0]))
    return RefineGoal(ctx.plan.hand or "right", heading)


def update_edge(ctx: PhaseContext, seen: Sighting) -> None:
    """Measure the edge of the surface under the target from this look; keep it in the odometry frame."""
    if seen.target is None or seen.estimate is None or seen.refused:  # a refused box is not the target's
        return
    height = ctx.perceiver.support_height_m()
    try:
        edge = find_support_edge(seen.frame, seen.target, seen.estimate.point_base_m, height)
    except EdgeNotFound as why:
        ctx.observe({"edge": None, "edge_error": str(why)})
        return
    T = seen.frame.base_odometry.T_odom_base()
    ctx.plan.edge_point_odom = apply(T, edge.point_base_m)
    ctx.plan.edge_normal_odom = T[:3, :3] @ edge.normal_base
    ctx.plan.edge_inside_m = edge.inside_m
    if math.isfinite(ctx.perceiver.support.uncertainty_m):  # measured: the map's surface, with this edge
        map_surface(ctx, seen.frame, edge, seen.estimate.point_base_m, height)
    ctx.observe({"edge": {"inside_m": round(edge.inside_m, 4), "inliers": edge.inliers, "line_px": edge.line_px}})


def map_surface(
    ctx: PhaseContext, frame: CameraFrame, edge: SupportEdge, target_base_m: np.ndarray, height: float
) -> None:
    """The map's surface: its height, this edge, and the extent seen on it (the edge's ends, the target)."""
    T = frame.base_odometry.T_odom_base()
    on_plane = [edge.point_base_m, target_base_m]
    for end in edge.line_px:
        try:
            point, _ = intersect_plane(frame.ray_base(end), (0.0, 0.0, height), (0.0, 0.0, 1.0))
        except GeometryError:
            continue  # an end above the horizon: the extent is what the rest shows
        if np.linalg.norm(point[:2] - target_base_m[:2]) <= MAP_SURFACE_REACH_M:  # a grazing ray lands far out
            on_plane.append(point)
    try:
        ctx.perceiver.world_map.measure_surface(
            height,
            ctx.perceiver.support.uncertainty_m,
            apply(T, edge.point_base_m),
            T[:3, :3] @ edge.direction_base,
            [apply(T, p) for p in on_plane],
        )
    except MapError as error:  # the map goes without this edge; the refine goes on
        ctx.observe({"note": f"the map did not take the edge: {error}"})


def grasp_stance(ctx: PhaseContext, target: np.ndarray) -> tuple[np.ndarray, float | None, np.ndarray | None]:
    """Where the target should sit in the base frame for the grasp, the heading change to square up, and
    the edge's outward normal (x, y) in the base frame (`stance_for`, with the edge measured so far)."""
    heading = ctx.adapter.state().base_odometry.theta_rad if ctx.plan.edge_normal_odom is not None else 0.0
    plan = ctx.plan
    return stance_for(
        plan.hand or "right",
        ctx.settings.grasp,
        plan.edge_normal_odom,
        plan.edge_inside_m,
        heading,
        plan.stance_closer_m,
    )


# -- reach, grasp, verify, lift ----------------------------------------------------------


def plan_reach(ctx: PhaseContext) -> ReachPlan:
    g = ctx.settings.grasp
    hand = ctx.plan.hand or choose_hand(ctx.target(), g.hand)
    ctx.plan.hand = hand
    target = ctx.target() - np.array([0.0, 0.0, GRASP_BELOW_MID_HEIGHT_M])
    start = measured_joints(ctx)
    start.update(preliminary_posture(hand))
    grasp = ctx.kinematics.solve(IkRequest(hand, tuple(target), SIDE_GRASP, start=start, use_preliminary_posture=False))
    ik = ctx.kinematics.settings
    refuse_for_balance(ctx, "grasp", grasp)
    if not grasp.reached:
        cause = FailureCause.UNREACHABLE if grasp.residual_m > UNREACHABLE_RESIDUAL_M else FailureCause.IK_FAILED
        raise PhaseFailure(cause, f"the grasp point is {grasp.residual_m * 100:.1f} cm out of the hand's reach")
    T_grasp = ctx.kinematics.fk(ARMS[hand].grasp_frame, grasp.joints)
    approach = T_grasp[:3, 0].copy()
    approach[2] = 0.0
    approach /= max(float(np.linalg.norm(approach)), 1e-9)
    orientation = FullOrientation(tuple(map(tuple, T_grasp[:3, :3])))

    def solve(point: np.ndarray, held_kg: float = 0.0):
        return ctx.kinematics.solve(
            IkRequest(
                hand, tuple(point), orientation, start=grasp.joints, use_preliminary_posture=False, held_mass_kg=held_kg
            )
        )

    pregrasp = solve(target - g.pregrasp_backoff_m * approach)
    # The lift holds the object: its weight, as heavy as the hand can lift, counts in the balance.
    lift = solve(target + np.array([0.0, 0.0, g.lift_m]), g.held_mass_allowance_kg)
    for name, result in (("pre-grasp", pregrasp), ("lift", lift)):
        refuse_for_balance(ctx, name, result)
        if not result.reached:
            raise PhaseFailure(
                FailureCause.IK_FAILED, f"no IK solution for the {name} point ({result.residual_m * 100:.1f} cm off)"
            )
    margin = ik.com_margin_m if ik.constrain_com else None
    return ReachPlan(hand, [float(v) for v in target], pregrasp, grasp, lift, margin)


def refuse_for_balance(ctx: PhaseContext, name: str, result: IkResult) -> None:
    """A point the balance keeps out of reach ends the reach as unreachable, and the next refine stands closer
    by what the hand fell short (and a little more)."""
    if result.reached or not result.limited_by_balance:
        return
    ctx.plan.stance_closer_m = min(ctx.plan.stance_closer_m + result.residual_m + 0.02, MAX_STANCE_CLOSER_M)
    raise PhaseFailure(
        FailureCause.UNREACHABLE,
        f"the {name} point needs more lean than the balance allows: {result.residual_m * 100:.1f} cm short with "
        f"the centre of mass {ctx.kinematics.settings.com_margin_m * 100:.0f} cm inside the wheels",
    )


@contextmanager
def arm_protection_off(ctx: PhaseContext) -> Iterator[None]:
    """Arm motions over the table, with the arms' collision protection off where the robot's owner allows
    it (`[robot] allow_disabling_arm_protection`, NAOqi 2.5 only): it clips the arm to a crawl near a desk."""
    allowed = ctx.settings.robot.allow_disabling_arm_protection
    off = allowed and ctx.adapter.set_arm_protection(False)
    if allowed and not off:
        ctx.observe({"note": "the robot keeps its arm protection on (NAOqi 2.9): the arm moves slowly near the table"})
    try:
        yield
    finally:
        if off:
            ctx.adapter.set_arm_protection(True)


def arm_and_legs(hand: str) -> list[str]:
    return [*ARMS[hand].joints, *LEG_JOINTS]


def swing_to(ctx: PhaseContext, hand: str, goal: dict[str, float], held_kg: float = 0.0) -> None:
    """Arm and legs to `goal`, slowly enough that the swing stays quasi-static: the ZMP never more than
    `[grasp] max_swing_zmp_shift_m` from the centre of mass on its way (its static margin is the IK's)."""
    g = ctx.settings.grasp
    joints = arm_and_legs(hand)
    k, frame = ctx.kinematics, ARMS[hand].grasp_frame

    def com_at(q: dict[str, float]) -> np.ndarray:
        return com_with_load(k.com(q), k.mass_kg, k.fk(frame, q)[:3, 3], held_kg)

    start, end = com_at(measured_joints(ctx)), com_at(goal)
    travel = float(np.linalg.norm((end - start)[:2]))
    height = float(min(start[2], end[2]))
    duration = max(g.arm_move_s, quasi_static_duration_s(travel, height, g.max_swing_zmp_shift_m))
    with arm_protection_off(ctx):
        ctx.adapter.interpolate_angles(joints, [goal[n] for n in joints], duration)


def measured_joints(ctx: PhaseContext) -> dict[str, float]:
    """The measured joint angles, clamped into the model's limits (a motor pressed a hair past its stop)."""
    limits = ctx.kinematics.limits
    return {
        n: min(max(v, limits[n][0]), limits[n][1]) for n, v in ctx.adapter.state().joints_rad.items() if n in limits
    }


def run_reach(ctx: PhaseContext) -> None:
    plan = plan_reach(ctx)
    ctx.plan.reach = plan
    ctx.observe({"preview": plan.preview()})
    if not ctx.approve(plan):
        raise PhaseFailure(FailureCause.STOPPED_BY_OPERATOR, "the operator turned the reach preview down")
    g = ctx.settings.grasp
    ctx.adapter.open_hand(plan.hand)
    tucked = tucked_posture(plan.hand, g.tuck_elbow_roll_rad)
    ctx.adapter.interpolate_angles(list(tucked), list(tucked.values()), g.arm_move_s)
    for name, solution in (("pre-grasp", plan.pregrasp), ("grasp", plan.grasp)):
        swing_to(ctx, plan.hand, solution.joints)
        missed = hand_error_m(ctx, plan.hand, solution.joints)
        if missed > g.arm_blocked_m:
            raise PhaseFailure(
                FailureCause.COLLISION_BLOCKED,
                f"the hand stopped {missed * 100:.1f} cm short of the {name} point: something is in the arm's way",
            )


def tucked_posture(hand: str, elbow_roll_rad: float) -> dict[str, float]:
    """The preliminary posture with the elbow bent to `elbow_roll_rad` (mirrored for the left arm): the hand
    up and close to the chest, clear of an object at the grasp stance, on its way to the pre-grasp point."""
    posture = preliminary_posture(hand)
    elbow = next(name for name in posture if name.endswith("ElbowRoll"))
    posture[elbow] = math.copysign(elbow_roll_rad, posture[elbow])
    return posture


def hand_error_m(ctx: PhaseContext, hand: str, goal: dict[str, float]) -> float:
    """How far the hand is from where the goal posture puts it, by the measured joints."""
    frame = ARMS[hand].grasp_frame
    measured = measured_joints(ctx)
    return float(np.linalg.norm(ctx.kinematics.fk(frame, measured)[:3, 3] - ctx.kinematics.fk(frame, goal)[:3, 3]))


def run_grasp(ctx: PhaseContext) -> None:
    hand = _hand(ctx.plan)
    sent = ctx.adapter.close_hand(hand)
    ctx.observe({"hand_opening": round(sent.achieved_opening, 3)})


def hand_is_empty(ctx: PhaseContext, hand: str) -> tuple[bool, float]:
    opening = float(ctx.adapter.state().hand_opening[hand])
    return opening < ctx.settings.grasp.empty_hand_opening, opening


def run_verify(ctx: PhaseContext) -> None:
    hand = _hand(ctx.plan)
    empty, opening = hand_is_empty(ctx, hand)
    ctx.observe({"hand_opening": round(opening, 3), "empty": empty})
    if empty:
        raise PhaseFailure(FailureCause.GRASP_MISSED, f"the {hand} hand closed to {opening:.2f}: it holds nothing")


def run_lift(ctx: PhaseContext) -> None:
    hand = _hand(ctx.plan)
    reach = ctx.plan.reach
    if reach is None:
        raise PhaseFailure(FailureCause.IK_FAILED, "no reach plan to lift from: run the reach first")
    swing_to(ctx, hand, reach.lift.joints, ctx.settings.grasp.held_mass_allowance_kg)
    ctx.adapter.wait(SETTLE_AFTER_LIFT_S)
    empty, opening = hand_is_empty(ctx, hand)
    ctx.observe({"hand_opening": round(opening, 3)})
    if empty:
        raise PhaseFailure(FailureCause.DROPPED, f"the {hand} hand lost the object while lifting")
    look_at(ctx, "bottom", np.array(reach.target_base_m) + np.array([0.0, 0.0, ctx.settings.grasp.lift_m]))
    ctx.keep_frame("lifted", ctx.perceiver.capture("bottom"))


def recover_arm(ctx: PhaseContext, back_off_m: float) -> None:
    """After a miss or a drop: open the hand, bring the arm back, step away from the table."""
    hand = ctx.plan.hand or "right"
    ctx.adapter.open_hand(hand)
    if ctx.plan.reach is not None:
        swing_to(ctx, hand, ctx.plan.reach.pregrasp.joints)
    ctx.adapter.go_to_posture("Stand")
    if back_off_m > 0:
        ctx.adapter.move_to(-back_off_m, 0.0, 0.0)
    ctx.plan.reach = None
    ctx.plan.blocked_at_table = False


def _hand(plan: GraspPlan) -> str:
    if plan.hand is None:
        raise PhaseFailure(FailureCause.IK_FAILED, "no hand chosen yet: run the refine or the reach first")
    return plan.hand


PHASE_BODIES = {
    Phase.SEARCH: run_search,
    Phase.APPROACH: run_approach,
    Phase.REFINE: run_refine,
    Phase.REACH: run_reach,
    Phase.GRASP: run_grasp,
    Phase.VERIFY: run_verify,
    Phase.LIFT: run_lift,
}
