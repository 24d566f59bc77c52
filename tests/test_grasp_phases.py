"""Each grasp phase on its own, from a prepared simulated world, and every way a phase can fail.

Worlds put the robot where the phase under test starts (earlier phases run only to give it a
target); the simulator's ground truth judges the outcome. Perception is the sim oracle: exact, and
fast, so what is measured here is the planning and its failure handling.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pytest

from backend.errors import RobotReplyError, RobotStoppedError, RobotTimeoutError, SessionStateError, TargetRejected
from backend.planner.records import FailureCause, Phase, PhaseOutcome, SessionEvent, SessionStatus
from backend.sessions.store import SessionStore
from robot_adapters.sim.scenario import Furniture
from tests.support.grasp_sim import ORACLE, grasp_sim, last_with, remove_bottle, world_before_bottle

G = ORACLE.grasp
MID_HEIGHT = 0.5  # depth estimators (and the oracle) report the bottle's axis at half its height
ARM = ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw")


def bearing_deg(point_base) -> float:
    return math.degrees(math.atan2(point_base[1], point_base[0]))


def assert_succeeded(record) -> None:
    assert record.outcome is PhaseOutcome.SUCCEEDED, (record.phase, record.cause, record.message)


# -- each phase, succeeding ------------------------------------------------------------------------


def test_search_finds_the_bottle_behind_the_robot_and_faces_it_with_a_target_within_5_cm():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5, heading_rad=math.pi)) as (sim, machine):
        assert abs(bearing_deg(sim.truth.target_point_in_base(MID_HEIGHT))) > 150  # it starts facing away

        record = machine.run_phase(Phase.SEARCH)

        assert_succeeded(record)
        truth = sim.truth.target_point_in_base(MID_HEIGHT)
        target = machine.perceiver.target_in_base()
        assert target is not None and np.linalg.norm(target - truth) < 0.05
        assert abs(bearing_deg(truth)) < 5  # turned to face it
        assert machine.next_phase is Phase.APPROACH
        assert record.commands and record.observations  # what it did and saw is on record
        assert record.inputs["target_base_m"] is None  # it had no target to start from


def test_a_search_after_the_target_was_lost_looks_first_where_the_map_last_saw_it():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        assert_succeeded(machine.run_phase(Phase.SEARCH))
        assert machine.perceiver.world_map.target is not None
        sim.adapter.move_to(0.0, 0.0, 2.5)  # turned away, as a lost target may leave the robot

        record = machine.run_phase(Phase.SEARCH)

        assert_succeeded(record)
        notes = [o["note"] for o in record.observations if "note" in o]
        assert any("where the map last saw the target" in n for n in notes)
        looks = [o["look"] for o in record.observations if "look" in o]
        assert looks[0]["target"] is not None  # the first look, at the mapped place, saw it: no scan around
        truth = sim.truth.target_point_in_base(MID_HEIGHT)
        assert abs(bearing_deg(truth)) < 5


def test_approach_from_a_metre_and_a_half_ends_at_the_stand_off_facing_the_bottle():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        assert_succeeded(machine.run_phase(Phase.SEARCH))

        record = machine.run_phase(Phase.APPROACH)

        assert_succeeded(record)
        truth = sim.truth.target_point_in_base(MID_HEIGHT)
        assert math.hypot(truth[0], truth[1]) == pytest.approx(G.approach_standoff_m, abs=0.06)
        assert abs(bearing_deg(truth)) < 5
        assert [c["command"] for c in record.commands].count("move_to") >= 2  # legs, then squaring up
        assert machine.next_phase is Phase.REFINE


def test_approach_goes_round_a_box_the_lasers_mapped_on_the_straight_way_in():
    world = world_before_bottle(trial=0, distance_m=2.2)
    x, y, _ = world.robot_start
    # A low box (under the bottle's line of sight) standing on the floor 0.9 m ahead, across the way in.
    box = Furniture(centre_m=(x + 0.9, y), yaw_rad=0.0, width_m=0.3, depth_m=0.3, height_m=0.3, colour=(0.3, 0.3, 0.6))
    world = dataclasses.replace(world, furniture=(*world.furniture, box))
    with grasp_sim(world) as (sim, machine):
        assert_succeeded(machine.run_phase(Phase.SEARCH))
        mapped = [o.point_odom_m for o in machine.map_snapshot().obstacles if o.source == "lasers"]
        near_box = [p for p in mapped if abs(p[0] - 0.9) < 0.25 and abs(p[1]) < 0.25]
        assert near_box, "the lasers did not map the box"

        record = machine.run_phase(Phase.APPROACH)

        assert_succeeded(record)
        notes = [o["note"] for o in record.observations if "note" in o]
        assert any("round it" in n for n in notes), notes
        assert not any("security distance stopped the move" in n for n in notes), notes
        truth = sim.truth.target_point_in_base(MID_HEIGHT)
        assert math.hypot(truth[0], truth[1]) == pytest.approx(G.approach_standoff_m, abs=0.08)


def test_refine_from_the_stand_off_puts_the_target_within_max_error_of_the_ideal_grasp_point():
    with grasp_sim(world_before_bottle(trial=0, distance_m=G.approach_standoff_m)) as (sim, machine):
        assert_succeeded(machine.run_phase(Phase.SEARCH))

        record = machine.run_phase(Phase.REFINE)

        assert_succeeded(record)
        last = last_with(record, "error_m")
        assert last["error_m"] <= G.max_error_m
        assert last["heading_error_rad"] <= G.max_heading_error_rad
        # The simulator agrees: the bottle stands where the grasp wants it.
        truth = sim.truth.target_point_in_base(MID_HEIGHT)
        assert np.linalg.norm(truth[:2] - np.array(last["ideal_base_m"])) <= G.max_error_m + 0.005
        assert machine.plan.hand == "right"  # the configured hand
        assert machine.next_phase is Phase.REACH


def test_reach_grasp_verify_and_lift_from_a_refined_pose_hold_the_bottle_clear_of_the_table():
    with grasp_sim(world_before_bottle(trial=2, distance_m=G.approach_standoff_m)) as (sim, machine):
        assert_succeeded(machine.run_phase(Phase.SEARCH))
        assert_succeeded(machine.run_phase(Phase.REFINE))

        for phase in (Phase.REACH, Phase.GRASP, Phase.VERIFY, Phase.LIFT):
            record = machine.run_phase(phase)
            assert_succeeded(record)

        assert sim.truth.held_by() == machine.plan.hand == "right"
        assert sim.truth.target_height_above_table_m() > 0.05
        assert machine.session.status is SessionStatus.SUCCEEDED and machine.next_phase is None
        reach = machine.phases[2]
        assert "preview" in reach.observations[0]  # the IK preview came before any motion
        assert last_with(machine.phases[4], "hand_opening")["hand_opening"] > G.empty_hand_opening


# -- each failure cause ---------------------------------------------------------------------------------


def test_verify_on_an_empty_hand_fails_with_grasp_missed():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        machine.plan.hand = "right"
        assert_succeeded(machine.run_phase(Phase.GRASP))  # closes on air

        record = machine.run_phase(Phase.VERIFY)

        assert record.outcome is PhaseOutcome.FAILED and record.cause is FailureCause.GRASP_MISSED
        seen = last_with(record, "empty")
        assert seen["empty"] is True and seen["hand_opening"] < G.empty_hand_opening
        assert sim.truth.held_by() is None
        assert machine.next_phase is Phase.REFINE  # the miss is recovered: back off, refine, reach again


@pytest.fixture(scope="module")
def idle_machine():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        yield machine


@pytest.mark.parametrize(
    ("point", "reason"),
    [
        ((-0.5, 0.0, 0.75), "behind"),
        ((0.0, 0.6, 0.75), "behind"),  # beside is not ahead: turn first
        ((6.0, 0.0, 0.75), "5 m"),
        ((3.0, 4.1, 0.75), "5 m"),  # just over 5 m, off to the side
        ((1.0, 0.0, 2.0), "high"),
        ((1.0, 0.0, -0.1), "high"),
        ((float("nan"), 0.0, 0.75), "finite"),
        ((1.0, 0.0), "three"),
    ],
)
def test_an_operator_target_behind_the_robot_or_out_of_its_reach_is_rejected_with_a_reason(idle_machine, point, reason):
    with pytest.raises(TargetRejected, match=reason):
        idle_machine.set_target_point(point)
    assert idle_machine.perceiver.operator_point_odom is None
    assert idle_machine.perceiver.target_in_base() is None


def test_an_operator_click_outside_the_image_is_rejected_with_a_reason(idle_machine):
    with pytest.raises(TargetRejected, match="outside"):
        idle_machine.set_target_pixel("top", (400.0, 20.0))
    assert idle_machine.perceiver.operator_point_odom is None


def test_a_target_that_vanishes_mid_approach_ends_it_with_lost_target_and_a_new_search_next():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        assert_succeeded(machine.run_phase(Phase.SEARCH))
        removed = []

        def take_it_after_the_first_leg(item):
            if (
                not removed
                and isinstance(item, SessionEvent)
                and item.kind == "command"
                and item.phase is Phase.APPROACH
                and item.data["command"] == "move_to"
            ):
                remove_bottle(sim)
                removed.append(item)

        machine.listeners.append(take_it_after_the_first_leg)
        record = machine.run_phase(Phase.APPROACH)

        assert removed, "the approach never drove"
        assert record.outcome is PhaseOutcome.FAILED and record.cause is FailureCause.LOST_TARGET
        assert record.message
        looks = [o["look"] for o in record.observations if "look" in o]
        assert looks and all(look["target"] is None for look in looks)  # it looked for it, and again
        assert machine.next_phase is Phase.SEARCH and not machine.finished


@pytest.fixture(scope="module")
def stopped_mid_approach():
    """A session stopped by the operator (from a timer thread) while the approach drives."""
    with grasp_sim(world_before_bottle(trial=0, distance_m=3.0)) as (sim, machine):
        assert_succeeded(machine.run_phase(Phase.SEARCH))
        timers = []

        def stop_soon_after_it_starts(item):
            if isinstance(item, SessionEvent) and item.kind == "phase_started" and item.phase is Phase.APPROACH:
                timers.append(threading.Timer(0.1, machine.stop))
                timers[-1].start()

        machine.listeners.append(stop_soon_after_it_starts)
        record = machine.run_phase(Phase.APPROACH)
        timers[0].join()
        pose, joints = sim.truth.robot_pose(), sim.adapter.state().joints_rad
        sim.adapter.wait(1.0)  # a second of robot time, nothing commanded
        yield sim, machine, record, pose, joints


def test_a_stop_mid_phase_ends_it_and_the_session_as_stopped_by_the_operator(stopped_mid_approach):
    sim, machine, record, _, _ = stopped_mid_approach
    assert record.phase is Phase.APPROACH
    assert record.outcome is PhaseOutcome.FAILED and record.cause is FailureCause.STOPPED_BY_OPERATOR
    assert machine.session.status is SessionStatus.STOPPED
    assert machine.session.cause is FailureCause.STOPPED_BY_OPERATOR
    assert machine.next_phase is None
    with pytest.raises(SessionStateError):
        machine.run_phase()


def test_a_stopped_robot_stays_put_and_latched_until_resumed(stopped_mid_approach):
    sim, machine, _, pose_after_stop, joints_after_stop = stopped_mid_approach
    assert np.allclose(sim.truth.robot_pose(), pose_after_stop, atol=1e-6)
    joints = sim.adapter.state().joints_rad
    assert max(abs(joints[n] - joints_after_stop[n]) for n in joints) < 0.01
    state = sim.adapter.state()
    assert state.stopped and not state.base_moving
    with pytest.raises(RobotStoppedError):
        sim.adapter.move_to(0.1, 0.0, 0.0)
    with pytest.raises(SessionStateError, match="stopped"):  # nor can a new session start on it
        type(machine).create(sim.adapter, machine.settings, truth=sim.truth).start()


def test_a_stopped_robot_reports_no_joint_moving(stopped_mid_approach):
    sim, *_ = stopped_mid_approach
    assert not sim.adapter.state().joints_moving


def test_an_operator_target_beyond_the_arm_ends_the_reach_unreachable_before_the_arm_moves():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        table_height = sim.truth.world_spec.table.height_m
        machine.set_target_point((1.2, 0.0, table_height + 0.08))

        record = machine.run_phase(Phase.REACH)

        assert record.outcome is PhaseOutcome.FAILED
        assert record.cause in (FailureCause.UNREACHABLE, FailureCause.IK_FAILED)
        assert record.inputs["target_source"] == "operator"
        assert not any("preview" in o for o in record.observations)  # nothing to show, nothing approved
        arm_moves = [c for c in record.commands if c["command"] == "interpolate_angles" and ARM[0] in c["args"][0]]
        assert arm_moves == []  # the arm never went for it
        assert sim.truth.held_by() is None


def test_a_target_that_needs_more_lean_than_the_balance_allows_is_unreachable_and_the_stance_comes_closer():
    with grasp_sim(world_before_bottle(trial=0, distance_m=1.5)) as (sim, machine):
        table_height = sim.truth.world_spec.table.height_m
        # 0.70 m ahead at table height: reachable only by leaning the centre of mass past the wheels.
        machine.set_target_point((0.70, -0.14, table_height + 0.08))

        record = machine.run_phase(Phase.REACH)

        assert record.outcome is PhaseOutcome.FAILED and record.cause is FailureCause.UNREACHABLE
        assert "balance" in record.message
        assert machine.plan.stance_closer_m > 0.02  # the next refine stands closer
        assert sim.adapter.heartbeat().fault is None  # nothing tipped: the arm never went for it


class FrameFault:
    """The simulated robot whose camera gives no frame: it times out, or answers with a bad buffer."""

    def __init__(self, adapter, error: type[Exception]) -> None:
        self._adapter = adapter
        self._error = error

    def __getattr__(self, name):
        return getattr(self._adapter, name)

    def camera_frame(self, timeout_s: float = 2.0):
        raise self._error(f"no camera frame ({self._error.__name__})")


@pytest.mark.parametrize(
    ("error", "cause"),
    [(RobotTimeoutError, FailureCause.TIMEOUT), (RobotReplyError, FailureCause.ROBOT_FAULT)],
)
def test_a_camera_without_frames_ends_the_session_with_a_listed_cause_and_keeps_its_record(tmp_path, error, cause):
    with SessionStore(tmp_path) as store:
        world = world_before_bottle(trial=0, distance_m=1.5)
        with grasp_sim(world, store=store, wrap=lambda adapter: FrameFault(adapter, error)) as (_, machine):
            session = machine.run()

        assert session.status is SessionStatus.FAILED and session.cause is cause
        assert cause in FailureCause.__members__.values()
        kept = store.get_session(session.id)
        assert kept.status is SessionStatus.FAILED and kept.cause is cause and kept.ended_wall_s is not None
        (search,) = store.phases(session.id)
        assert search.phase is Phase.SEARCH and search.outcome is PhaseOutcome.FAILED and search.cause is cause
        assert error.__name__ in search.message
        kinds = [e.kind for e in store.events(session.id)]
        assert kinds[0] == "session_started" and kinds[-1] == "session_ended"
        assert "phase_started" in kinds and "phase_ended" in kinds
