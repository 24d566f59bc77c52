"""Grasping in the simulator: attached only with both paddles on the object, heavy objects slip."""

from __future__ import annotations

import dataclasses

import pytest

from backend.benchmarks.scripted_grasp import run_episode
from backend.benchmarks.sim_runs import NOT_HELD_DESPITE_SUCCESS, WRONG_OBJECT, Verdict, judged
from backend.config import SimSettings
from backend.kinematics.ik import Kinematics
from backend.kinematics.ik_problem import SIDE_GRASP, IkRequest
from backend.pepper import ARMS, LEG_JOINTS
from robot_adapters.sim.scenario import generate_world, load_scenario
from robot_adapters.sim.session import SimSession

STEPPED = SimSettings(realtime_factor=0.0)
REACH_JOINTS = [*ARMS["right"].joints, *LEG_JOINTS]


@pytest.fixture(scope="module")
def kinematics():
    return Kinematics()


def _world(trial=1, **bottle_changes):
    world = generate_world(load_scenario(), trial)
    return dataclasses.replace(world, target=dataclasses.replace(world.target, **bottle_changes))


def test_a_scripted_ground_truth_grasp_lifts_the_bottle(kinematics, tmp_path):
    with SimSession(_world(), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        result = run_episode(sim.adapter, sim.truth, kinematics)
        assert result.success, result
        assert sim.truth.held_by() == "right"
        assert sim.truth.target_height_above_table_m() > 0.08
        # The paddles stopped on the bottle: an empty hand would close to 0.02.
        assert sim.adapter.state().hand_opening["right"] > 0.2


def test_closing_the_hand_in_the_air_grasps_nothing_and_closes_fully(tmp_path):
    with SimSession(_world(), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        sim.adapter.open_hand("right")
        command = sim.adapter.close_hand("right")
        assert command.achieved_opening < 0.05
        assert sim.world.attachments == {} and sim.truth.held_by() is None


def _reach_beside_the_bottle(sim, kinematics, offset_m):
    """Put the open hand at the bottle, shifted by `offset_m` in the base frame."""
    from backend.benchmarks.scripted_grasp import _relative, _stand_off_pose

    sim.adapter.move_to(*_relative(sim.truth, _stand_off_pose(sim.truth, "right")))
    sim.adapter.open_hand("right")
    target = sim.truth.target_in_base() + offset_m
    start = {n: v for n, v in sim.adapter.state().joints_rad.items() if n in kinematics.limits}
    solution = kinematics.solve(IkRequest("right", tuple(target), SIDE_GRASP, start=start))
    assert solution.reached
    sim.adapter.interpolate_angles(REACH_JOINTS, [solution.joints[n] for n in REACH_JOINTS], 1.5)


def test_no_attachment_without_both_paddles_touching(kinematics, tmp_path):
    with SimSession(_world(), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        _reach_beside_the_bottle(sim, kinematics, (0.0, 0.0, 0.16))  # hand above the bottle, not around it
        sim.adapter.close_hand("right")
        assert sim.world.attachments == {}
        assert sim.truth.held_by() is None


def test_a_bottle_heavier_than_the_hand_can_lift_slips_out(kinematics, tmp_path):
    with SimSession(_world(mass_kg=0.45), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        result = run_episode(sim.adapter, sim.truth, kinematics)
        assert not result.success and result.failure == "grasp_missed"
        assert sim.truth.held_by() is None
        assert sim.truth.target_height_above_table_m() < 0.05  # back on the table (standing or fallen)


@pytest.mark.parametrize("grasp_mode", ["friction", "attach"])
def test_an_estop_keeps_the_grip_on_a_lifted_bottle(kinematics, tmp_path, grasp_mode):
    """Held where they are, squeezing paddles would stop squeezing: the stop holds the hands' command."""
    settings = STEPPED.model_copy(update={"grasp_mode": grasp_mode})
    with SimSession(_world(), settings, tmp_path) as sim:
        sim.adapter.connect()
        assert run_episode(sim.adapter, sim.truth, kinematics).success
        sim.adapter.stop()
        sim.adapter.wait(2.0)
        assert sim.truth.held_by() == "right"
        assert sim.truth.target_height_above_table_m() > 0.05


def test_a_hand_holding_a_look_alike_is_told_apart_from_one_holding_the_bottle(tmp_path):
    world = _world(trial=2)
    assert world.distractors, "the trial needs a distractor"
    with SimSession(world, STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        assert not sim.truth.holds_another_object()
        sim.world.attach("right", sim.world.distractors[0].body)
        assert sim.truth.holds_another_object() and sim.truth.held_by() is None


@pytest.mark.parametrize(
    ("said_success", "verdict", "expected"),
    [
        (True, Verdict(0.10, "right"), (True, None)),
        (True, Verdict(0.10, None, holds_another_object=True), (False, WRONG_OBJECT)),
        (True, Verdict(0.0, None), (False, NOT_HELD_DESPITE_SUCCESS)),
        (True, Verdict(0.01, "right"), (False, NOT_HELD_DESPITE_SUCCESS)),  # held, but not lifted
        (False, Verdict(0.0, None, holds_another_object=True), (False, "grasp_missed")),  # the session's own cause
    ],
)
def test_a_trial_is_judged_by_the_truth_not_by_what_the_session_said(said_success, verdict, expected):
    assert judged(said_success, None if said_success else "grasp_missed", verdict) == expected
