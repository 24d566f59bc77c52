"""NAOqi's collision reflexes in the simulated Pepper, and what the planner does when they fire."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import pytest

from backend.config import Settings, SimSettings
from backend.planner.context import RecordingAdapter
from backend.planner.phases import arm_protection_off, careful_move
from robot_adapters.sim.reflexes import ObstaclePoint, arm_speed_fraction, frontal_security_distance_m, security_breach
from robot_adapters.sim.scenario import generate_world, load_scenario
from robot_adapters.sim.session import SimSession

STEPPED = SimSettings(realtime_factor=0.0)
LEFT_ARM_OUT = {"LShoulderPitch": 1.0, "LShoulderRoll": 0.4, "LElbowRoll": -0.1}  # the hand near the wall


def bare_room_world():
    """World 0 with no furniture, the robot mid-room: the bare wall about 3.3 m to its left."""
    world = generate_world(load_scenario(), 0)
    return dataclasses.replace(world, robot_start=(-1.2, -0.3, 0.0), furniture=())


# -- the model ----------------------------------------------------------------------------------------


def test_the_security_distance_is_tangential_at_rest_and_orthogonal_at_full_speed():
    assert frontal_security_distance_m(0.0, 0.1, 0.4, 0.55) == pytest.approx(0.1)
    assert frontal_security_distance_m(0.55, 0.1, 0.4, 0.55) == pytest.approx(0.4)
    assert frontal_security_distance_m(0.275, 0.1, 0.4, 0.55) == pytest.approx(0.175)  # a quarter of the way
    assert frontal_security_distance_m(2.0, 0.1, 0.4, 0.55) == pytest.approx(0.4)


def test_only_an_obstacle_the_base_moves_towards_breaches_the_zone():
    ahead = ObstaclePoint(0.15, (1.0, 0.0), (1.0, 0.0, 0.1))
    assert security_breach([ahead], (0.3, 0.0), 0.1, 0.4, 0.55) is ahead  # zone 0.19 m at 0.3 m/s
    assert security_breach([ahead], (0.05, 0.0), 0.1, 0.4, 0.55) is None  # slowly, 0.15 m is outside it
    assert security_breach([ahead], (-0.3, 0.0), 0.1, 0.4, 0.55) is None  # backing away
    assert security_breach([ahead], (0.0, 0.3), 0.1, 0.4, 0.55) is None  # passing alongside


def test_an_arm_is_clipped_to_its_floor_share_at_contact_and_free_past_the_distance():
    assert arm_speed_fraction(0.0, 0.15, 0.1) == pytest.approx(0.1)
    assert arm_speed_fraction(0.075, 0.15, 0.1) == pytest.approx(0.55)
    assert arm_speed_fraction(0.15, 0.15, 0.1) == 1.0
    assert arm_speed_fraction(float("inf"), 0.15, 0.1) == 1.0


# -- the simulated Pepper -----------------------------------------------------------------------------


@pytest.fixture
def at_the_wall(tmp_path):
    """Close to the bare left wall, slowly: its skirt about the tangential distance from it."""
    with SimSession(bare_room_world(), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        sim.adapter.move_to(0.0, 3.5, 0.0, timeout_s=30.0, speed_mps=0.1)
        sim.adapter.reflex_events()
        yield sim


def test_an_arm_swung_at_a_wall_slows_down_and_says_so(at_the_wall):
    robot = at_the_wall.adapter
    command = robot.interpolate_angles(list(LEFT_ARM_OUT), list(LEFT_ARM_OUT.values()), 0.6)
    assert command.completed
    clipped = [e for e in robot.reflex_events() if e.kind == "ChainVelocityClipped"]
    assert clipped and {e.chain for e in clipped} == {"LArm"}
    assert all(e.obstacle_xyz[1] > 0.2 for e in clipped)  # the wall, to the left
    assert float(clipped[-1].detail) < 1.0


def test_with_arm_protection_off_the_same_swing_takes_its_commanded_time(at_the_wall):
    robot = at_the_wall.adapter
    t0 = robot.state().time_s
    robot.interpolate_angles(list(LEFT_ARM_OUT), list(LEFT_ARM_OUT.values()), 0.6)
    protected_s = robot.state().time_s - t0
    robot.go_to_posture("StandInit", 0.8)
    robot.reflex_events()
    assert robot.set_arm_protection(False)
    t0 = robot.state().time_s
    robot.interpolate_angles(list(LEFT_ARM_OUT), list(LEFT_ARM_OUT.values()), 0.6)
    free_s = robot.state().time_s - t0
    assert free_s < protected_s - 0.2
    assert not [e for e in robot.reflex_events() if e.kind == "ChainVelocityClipped"]


def test_a_robot_like_naoqi_2_9_refuses_to_switch_arm_protection_off(tmp_path):
    settings = STEPPED.model_copy(update={"arm_protection_can_be_disabled": False})
    with SimSession(bare_room_world(), settings, tmp_path) as sim:
        sim.adapter.connect()
        assert sim.adapter.set_arm_protection(False) is False
        assert sim.adapter.set_arm_protection(True) is True


# -- what the planner does ----------------------------------------------------------------------------


def phase_context(adapter, settings: Settings | None = None):
    log, notes = [], []
    return (
        SimpleNamespace(
            adapter=RecordingAdapter(adapter, log.append), settings=settings or Settings(), observe=notes.append
        ),
        log,
        notes,
    )


def test_a_move_the_security_distance_stops_is_finished_slowly_and_comes_closer(tmp_path):
    with SimSession(bare_room_world(), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        ctx, log, notes = phase_context(sim.adapter)

        sent = careful_move(ctx, 0.0, 3.5, 0.0)

        first, second = log
        assert first["sent"]["blocked_by_obstacle"] and first["reflexes"][0]["kind"] == "MoveFailed"
        assert second["speed_mps"] == ctx.settings.grasp.final_approach_speed_mps
        assert second["sent"]["achieved"]["y_m"] > 0.05  # the slow finish got further
        assert sent.blocked_by_obstacle  # still short of a goal inside the wall
        assert any("security distance" in n.get("note", "") for n in notes)
        _, y, _ = sim.truth.robot_pose()
        gap = sim.world.spec.room_size_m[1] / 2 - 0.05 - (y + 0.225)
        assert gap < 0.13  # close to the tangential 0.1 m


def test_a_move_nothing_stops_is_sent_once_at_full_speed(tmp_path):
    with SimSession(bare_room_world(), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        ctx, log, _ = phase_context(sim.adapter)
        assert careful_move(ctx, 0.4, 0.0, 0.0).completed
        assert len(log) == 1 and "speed_mps" not in log[0] and "reflexes" not in log[0]


def test_the_reach_switches_arm_protection_off_only_where_the_owner_allows_it(tmp_path):
    with SimSession(bare_room_world(), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        calls = []
        original = sim.adapter.set_arm_protection
        sim.adapter.set_arm_protection = lambda enabled: calls.append(enabled) or original(enabled)

        ctx, _, _ = phase_context(sim.adapter)
        with arm_protection_off(ctx):
            pass
        assert calls == []  # by default it stays on

        allowing = Settings().model_copy(
            update={"robot": Settings().robot.model_copy(update={"allow_disabling_arm_protection": True})}
        )
        ctx, _, _ = phase_context(sim.adapter, allowing)
        with arm_protection_off(ctx):
            assert calls == [False]
        assert calls == [False, True]  # and back on after the arm motion
