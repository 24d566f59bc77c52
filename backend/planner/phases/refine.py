"""refine: the bottom camera, two looks a sideways step apart (then back), measures the target (its looks
replace the top camera's); small base moves until it sits within max_error of the ideal grasp point for the
chosen hand."""

from __future__ import annotations

import math

import numpy as np

from backend.errors import EdgeNotFound, GeometryError, MapError, PhaseFailure
from backend.geometry.rays import intersect_plane
from backend.geometry.transforms import apply
from backend.perception.support_edge import SupportEdge, find_support_edge
from backend.planner.context import PhaseContext
from backend.planner.convergence import ConvergenceWatch, RefineGoal
from backend.planner.grasp_geometry import choose_hand, move_placing_target, stance_for
from backend.planner.perceiver import Sighting
from backend.planner.phases.approach import approach_legs, orbit
from backend.planner.phases.common import base_move, careful_move, measured_look
from backend.planner.phases.reach import plan_reach
from backend.planner.records import FailureCause
from robot_adapters.interface import CameraFrame, MoveCommand


def run_refine(ctx: PhaseContext) -> None:
    g = ctx.settings.grasp
    plan = ctx.plan
    plan.hand = plan.hand or choose_hand(ctx.target(), g.hand)  # a recovery may have chosen the other one
    position_error = heading_error = math.inf
    watch = ConvergenceWatch(
        g.refine_min_progress_m, g.refine_min_progress_rad, g.refine_stall_looks, g.edge_turn_new_goal_rad
    )
    looks, switched = 0, False
    for iteration in range(g.max_refine_iterations):
        ctx.check_time()
        looks = iteration + 1
        if math.hypot(*ctx.target()[:2]) > g.refine_range_m:  # the refined target is further than thought
            ctx.observe({"note": "the target is beyond the bottom camera's range: approaching again"})
            approach_legs(ctx, max_detours=1 if iteration == 0 else 0)  # the refine's own walks round do the rest
        seen = measured_look(ctx, "bottom", come_back=True, keep_as=f"refine-{iteration}")
        check_name(ctx)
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
        if position_error <= g.max_error_m and heading_error <= g.max_heading_error_rad and name_read(ctx):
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
            base_move(ctx, float(out[0]), float(out[1]), 0.0)
            base_move(ctx, float(pre[0] - out[0]), float(pre[1] - out[1]), move.theta_rad)
            sent = careful_move(ctx, back, 0.0, 0.0)
        else:
            sent = careful_move(ctx, move.x_m, move.y_m, move.theta_rad)
        if (
            sent.blocked_by_obstacle
            and not switched
            and g.switch_hand_when_blocked
            and furniture_beside_stance(ctx, sent)
        ):
            # A table leg where the base must stand for this hand: the other hand's stance is on the other
            # side of the target, away from it.
            switched, plan.hand = True, "left" if plan.hand == "right" else "right"
            ctx.observe({"note": f"furniture beside the grasp stance: the {plan.hand} hand instead"})
        elif sent.blocked_by_obstacle and plan.edge_normal_odom is None:
            # Blocked, and no table edge to square up to (a pale table on a pale floor, seen from its
            # corner): walk round the target to another side and look again from there.
            orbit(ctx, target, g.orbit_step_rad * (1 if iteration % 2 == 0 else -2))
        plan.blocked_at_table = sent.blocked_by_obstacle
    if not name_read(ctx):
        set_aside(ctx)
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


def name_read(ctx: PhaseContext) -> bool:
    """Whether the target bears the text asked for, as a close look read it (True when none was asked for)."""
    names = ctx.perceiver.names
    return names is None or names.verified


def check_name(ctx: PhaseContext) -> None:
    """After a close look: the object the track is on set aside once enough looks found no print naming it."""
    names = ctx.perceiver.names
    if names is None:
        return
    best = names.best
    ctx.observe(
        {
            "text": {
                "wanted": names.text,
                "verified": names.verified,
                "unread_looks": names.unread_looks,
                "best_read": None if best is None else best.read,
                "best_similarity": None if best is None else best.similarity,
            }
        }
    )
    if not names.verified and names.unread_looks >= ctx.settings.perception.text.max_unread_looks:
        set_aside(ctx)


def set_aside(ctx: PhaseContext) -> None:
    """This object is not the one named: left out from now on, and the search goes on (text_not_found)."""
    names = ctx.perceiver.names
    assert names is not None
    why = names.why_not()
    odometry = ctx.adapter.state().base_odometry
    names.set_aside(apply(odometry.T_odom_base(), ctx.target()))
    raise PhaseFailure(
        FailureCause.TEXT_NOT_FOUND,
        f"the {ctx.perceiver.look.target_label} here is not the one that says {names.text!r}: {why}",
    )


def furniture_beside_stance(ctx: PhaseContext, blocked: MoveCommand) -> bool:
    """Did the security distance stop `blocked` at an obstacle (its own MoveFailed's) on the side the stance
    lies, away from the hand? (The right hand's stance is left of the target.)"""
    if blocked.failure != "obstacle" or blocked.obstacle_xyz is None:
        return False
    y = blocked.obstacle_xyz[1]
    if abs(y) < ctx.settings.grasp.beside_m:  # dead ahead: the other hand's stance is no further from it
        return False
    return y > 0.0 if ctx.plan.hand == "right" else y < 0.0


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
    reach_m = ctx.settings.grasp.map_surface_reach_m
    for end in edge.line_px:
        try:
            point, _ = intersect_plane(frame.ray_base(end), (0.0, 0.0, height), (0.0, 0.0, 1.0))
        except GeometryError:
            continue  # an end above the horizon: the extent is what the rest shows
        if np.linalg.norm(point[:2] - target_base_m[:2]) <= reach_m:  # a grazing ray lands far out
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
