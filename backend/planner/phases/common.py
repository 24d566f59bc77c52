"""What several grasp phases share: base moves near furniture, head aims and looks, the two-look
triangulation, and the arm's swings and the hand's state."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from backend.errors import PhaseFailure
from backend.geometry.transforms import planar_between, planar_compose, wrap_angle
from backend.kinematics.balance import com_with_load, quasi_static_duration_s
from backend.pepper import ARMS, LEG_JOINTS
from backend.planner.context import GraspPlan, PhaseContext
from backend.planner.grasp_geometry import aim_head
from backend.planner.perceiver import Sighting
from backend.planner.records import FailureCause
from robot_adapters.interface import BasePose, MoveCommand

# Refusals the planner cannot work round: the session ends with the robot's cause and the operator's fix.
MOVE_REFUSALS = {
    "hatch_open": (
        FailureCause.HATCH_OPEN,
        "the charging hatch is open, and Pepper refuses to drive with it open: close the charging hatch "
        "(the flap low on its back), then start again",
    ),
    "low_battery": (FailureCause.LOW_BATTERY, "the base stopped with the battery nearly empty: charge the robot"),
}


def base_move(
    ctx: PhaseContext, x_m: float, y_m: float, theta_rad: float, timeout_s: float = 30.0, speed_mps: float | None = None
) -> MoveCommand:
    """Every base move of the phases. A move the robot refuses for a cause the planner cannot work round (the
    charging hatch open, the battery low) ends the session with that cause. One interrupted by push recovery
    (someone pushed the robot) goes on once from where it stopped; pushed again, the session ends."""
    capped = {} if speed_mps is None else {"speed_mps": speed_mps}  # the robot's own speed unless capped
    sent = ctx.adapter.move_to(x_m, y_m, theta_rad, timeout_s=timeout_s, **capped)
    if sent.failure == "push_recovery":
        ctx.observe({"note": "push recovery interrupted the move (the robot was pushed): the rest of it once more"})
        a = sent.achieved
        rest = planar_between((a.x_m, a.y_m, a.theta_rad), (x_m, y_m, theta_rad))
        again = ctx.adapter.move_to(*rest, timeout_s=timeout_s, **capped)
        # One move as the callers see it: the whole request, and what the two pieces achieved together.
        b = again.achieved
        total = planar_compose((a.x_m, a.y_m, a.theta_rad), (b.x_m, b.y_m, b.theta_rad))
        sent = dataclasses.replace(
            again,
            x_m=float(x_m),
            y_m=float(y_m),
            theta_rad=float(theta_rad),
            achieved=BasePose(*total),
            duration_s=sent.duration_s + again.duration_s,
        )
        if sent.failure == "push_recovery":
            raise PhaseFailure(
                FailureCause.ROBOT_FAULT, "the robot was pushed twice during one move: keep people clear of it"
            )
    if sent.failure in MOVE_REFUSALS:
        raise PhaseFailure(*MOVE_REFUSALS[sent.failure])
    if sent.failure == "internal_stop":
        ctx.observe({"note": "NAOqi stopped the move without saying why (another client, a newer move?)"})
    return sent


def careful_move(ctx: PhaseContext, x_m: float, y_m: float, theta_rad: float, timeout_s: float = 30.0):
    """A base move near furniture. Stopped short by the base's security distance (a MoveFailed raised during
    this move, at the obstacle it names), the rest goes again slowly: the zone shrinks with speed, down to its
    tangential 0.1 m."""
    sent = base_move(ctx, x_m, y_m, theta_rad, timeout_s=timeout_s)
    if sent.failure != "obstacle" or sent.obstacle_xyz is None:
        return sent
    a = sent.achieved
    rest = planar_between((a.x_m, a.y_m, a.theta_rad), (x_m, y_m, theta_rad))
    speed = ctx.settings.grasp.final_approach_speed_mps
    ctx.observe(
        {
            "note": f"the base's security distance stopped the move: the last {math.hypot(*rest[:2]) * 100:.0f} cm "
            f"at {speed} m/s",
            "obstacle_base_m": [round(v, 3) for v in sent.obstacle_xyz],
        }
    )
    return base_move(ctx, *rest, timeout_s=timeout_s, speed_mps=speed)


def turn(ctx: PhaseContext, angle_rad: float) -> None:
    """Turn the base in place; when collision protection refuses (a leg or a wall by a wheel), step away
    (back, else sideways) and finish the turn there."""
    sent = base_move(ctx, 0.0, 0.0, angle_rad)
    if not sent.blocked_by_obstacle:
        return
    left = wrap_angle(angle_rad - sent.achieved.theta_rad)
    back = ctx.settings.grasp.turn_back_off_m
    for dx, dy in ((-back, 0.0), (0.0, back), (0.0, -back)):
        step = base_move(ctx, dx, dy, 0.0)
        if step.blocked_by_obstacle:
            continue
        again = base_move(ctx, 0.0, 0.0, left)
        if not again.blocked_by_obstacle:
            return
        left = wrap_angle(left - again.achieved.theta_rad)
    ctx.observe({"note": f"the base could not turn the last {math.degrees(left):.0f} deg: something is in the way"})


def look_at(ctx: PhaseContext, camera: str, point_base: np.ndarray) -> None:
    yaw, pitch = aim_head(ctx.model, ctx.adapter.state().joints_rad, camera, point_base)
    ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw, pitch], ctx.settings.grasp.head_move_s)


def sight(ctx: PhaseContext, camera: str, keep_as: str | None = None) -> Sighting:
    resolution = ctx.plan.top_resolution if camera == "top" else "qvga"
    seen = ctx.perceiver.sight(camera, resolution=resolution)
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
        base_move(ctx, -move.achieved.x_m, -move.achieved.y_m, 0.0)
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
        base_move(ctx, -move.achieved.x_m, -move.achieved.y_m, 0.0)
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
    move_s = ctx.settings.grasp.head_move_s
    for dyaw, dpitch in ((0.25, 0.0), (-0.25, 0.0), (0.0, 0.2), (0.0, -0.2)):
        ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw + dyaw, pitch + dpitch], move_s)
        seen = sight(ctx, camera)
        if seen.target is not None:
            return seen
    raise PhaseFailure(FailureCause.LOST_TARGET, f"the {camera} camera no longer sees the target")


def sweep(ctx: PhaseContext, camera: str, yaw: float, pitch: float) -> Sighting | None:
    """Look at (yaw, pitch), then a little around it, until the target is confirmed."""
    move_s = ctx.settings.grasp.head_move_s
    for dyaw, dpitch in ((0.0, 0.0), (0.12, 0.0), (-0.12, 0.0), (0.0, 0.12), (0.0, -0.12)):
        ctx.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [yaw + dyaw, pitch + dpitch], move_s)
        seen = sight(ctx, camera)
        if seen.target is not None:
            return seen
    return None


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


def hand_is_empty(ctx: PhaseContext, hand: str) -> tuple[bool, float]:
    opening = float(ctx.adapter.state().hand_opening[hand])
    return opening < ctx.settings.grasp.empty_hand_opening, opening


def _hand(plan: GraspPlan) -> str:
    if plan.hand is None:
        raise PhaseFailure(FailureCause.IK_FAILED, "no hand chosen yet: run the refine or the reach first")
    return plan.hand
