"""The simulated Pepper: the adapter contract, plus what only a simulator can show."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from backend.config import SimSettings
from backend.geometry.transforms import apply, invert, planar_transform
from robot_adapters.interface import RobotAdapter
from robot_adapters.sim.adapter import SimRobotAdapter
from robot_adapters.sim.scenario import generate_world, load_scenario
from robot_adapters.sim.session import GroundTruth, SimSession
from tests.contract.adapter_contract import AdapterContract, WatchdogContract
from tests.support.grasp_sim import DATASHEET_SCENARIO

STEPPED = SimSettings(realtime_factor=0.0)


def open_space_world(**changes):
    """Default world 0 with the robot in the middle of the room, facing 2.5 m of free floor."""
    world = generate_world(load_scenario(), 0)
    return dataclasses.replace(world, **{"robot_start": (-1.2, -0.3, 0.0), **changes})


@pytest.fixture
def sim(tmp_path):
    with SimSession(open_space_world(), STEPPED, asset_dir=tmp_path) as session:
        session.adapter.connect()
        yield session


@pytest.fixture
def adapter(sim):
    return sim.adapter


class TestSimulatedPepperKeepsTheContract(AdapterContract, WatchdogContract):
    pass


def test_ground_truth_is_not_reachable_through_the_adapter(sim):
    interface = {name for name in dir(RobotAdapter) if not name.startswith("_")}
    public = {name for name in dir(sim.adapter) if not name.startswith("_")}
    # NAOqi's non-latching stops, its commanded angles (getAngles without sensors), setStiffnesses' motors
    # on without a posture, the wall clock at the last exposure (ALImage's stamp) and the floor sensors' raw
    # ALMemory values, a person standing a fallen robot up (the virtual Pepper's owner), the hands' stiffness
    # (setStiffnesses / getStiffnesses on a hand), a joint's sensor sample with its stamp (ALMemory's key), nothing
    # more.
    extra = {"halt_base", "halt_joints", "commanded_angles", "motors_on", "last_capture_epoch_s", "floor_memory_values"}
    extra |= {"stand_up", "hand_stiffness", "set_hand_stiffness", "joint_sample"}
    assert public - interface == extra
    for value in vars(sim.adapter).values():
        assert not isinstance(value, GroundTruth)


def test_the_base_refuses_to_drive_into_a_wall(tmp_path):
    with SimSession(open_space_world(furniture=()), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        _drive_into_the_left_wall(sim)


def _gap_to_left_wall_m(sim) -> float:
    _, y, _ = sim.truth.robot_pose()
    return sim.world.spec.room_size_m[1] / 2 - 0.05 - (y + 0.225)  # wall face to skirt edge


def _drive_into_the_left_wall(sim, speed_mps=None):
    adapter = sim.adapter
    command = adapter.move_to(0.0, 3.5, 0.0, timeout_s=30.0, speed_mps=speed_mps)  # the wall is ~3.3 m away
    assert command.blocked_by_obstacle and not command.completed
    return command


def test_the_security_distance_grows_with_speed_as_naoqi_documents(tmp_path):
    """NAOqi: 0.10 m tangential, 0.40 m straight ahead at full speed, proportional to the stopping distance
    in between (robot_adapters/sim/reflexes.py)."""
    s = STEPPED
    with SimSession(open_space_world(furniture=()), s, tmp_path) as sim:
        sim.adapter.connect()
        _drive_into_the_left_wall(sim)  # at moveTo's cruise speed, 0.35 m/s
        fast_gap = _gap_to_left_wall_m(sim)
        expected = (
            s.tangential_security_distance_m
            + (s.orthogonal_security_distance_m - s.tangential_security_distance_m) * (s.base_speed_mps / 0.55) ** 2
        )
        assert fast_gap == pytest.approx(expected, abs=0.02)
        (event,) = [e for e in sim.adapter.reflex_events() if e.kind == "MoveFailed"]
        assert (event.chain, event.detail, event.status) == ("Base", "Safety", 1)  # stopped on the way
        assert event.obstacle_xyz[1] == pytest.approx(fast_gap + 0.225, abs=0.03)  # the wall, to the left

        _drive_into_the_left_wall(sim, speed_mps=0.1)  # slowly (MaxVelXY's least): it comes closer
        slow_gap = _gap_to_left_wall_m(sim)
        assert s.tangential_security_distance_m - 0.005 <= slow_gap < fast_gap - 0.08
        assert slow_gap < s.tangential_security_distance_m + 0.02

        sim.adapter.reflex_events()
        refused = sim.adapter.move_to(0.0, 0.3, 0.0, speed_mps=0.1)  # closer is refused at once
        assert refused.blocked_by_obstacle and abs(refused.achieved.y_m) < 0.01
        assert [e.kind for e in sim.adapter.reflex_events()] == ["MoveFailed"]
        away = sim.adapter.move_to(0.0, -0.3, 0.0)  # and moving away is always allowed
        assert away.completed


def test_without_noise_odometry_is_the_true_motion(sim):
    start = sim.truth.robot_pose()
    sim.adapter.move_to(0.5, 0.2, 1.0)
    end = sim.truth.robot_pose()
    moved = invert(planar_transform(*start)) @ planar_transform(*end)
    odometry = sim.adapter.state().base_odometry
    assert (moved[0, 3], moved[1, 3]) == pytest.approx((odometry.x_m, odometry.y_m), abs=1e-6)


def test_with_noise_odometry_drifts_from_the_true_motion(tmp_path):
    with SimSession(open_space_world(odometry_noise=0.1, actuation_noise=0.1), STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        start = sim.truth.robot_pose()
        sim.adapter.move_to(1.0, 0.0, 0.0)
        end = sim.truth.robot_pose()
        odometry = sim.adapter.state().base_odometry
        true_distance = math.dist(start[:2], end[:2])
        assert abs(true_distance - math.hypot(odometry.x_m, odometry.y_m)) > 1e-3


def test_the_same_world_renders_the_same_image(tmp_path):
    images = []
    for _ in range(2):
        with SimSession(open_space_world(), STEPPED, tmp_path) as sim:
            sim.adapter.connect()
            sim.adapter.move_to(0.0, 0.0, 0.3)
            images.append(sim.adapter.camera_frame().image_rgb)
    assert np.array_equal(images[0], images[1])


def test_the_bottle_appears_where_the_camera_model_projects_it(tmp_path):
    world = generate_world(DATASHEET_SCENARIO, 0)
    bottle_x, bottle_y, _ = world.target.position_m
    world = dataclasses.replace(world, robot_start=(bottle_x - 1.4, bottle_y + 0.2, 0.0))  # the table faces -x
    with SimSession(world, STEPPED, tmp_path) as sim:
        adapter, truth = sim.adapter, sim.truth
        adapter.connect()
        bottle = truth.target_in_base()
        adapter.move_to(0.0, 0.0, math.atan2(bottle[1], bottle[0]))
        adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [0.0, 0.3], 0.5)  # look down at the table
        adapter.select_camera("top")
        frame = adapter.camera_frame()
        point = apply(invert(planar_transform(*truth.robot_pose()) @ frame.T_base_camera), truth.target_centre_world())
        u, v = frame.intrinsics.project(point)
        _, camera, mask = truth.last_segmentation()
        rows, cols = np.nonzero((mask & ((1 << 24) - 1)) == truth.target_body)
        assert camera == "top" and len(rows) > 20
        assert cols.min() <= u <= cols.max() and rows.min() <= v <= rows.max()
        assert abs(np.median(cols) - u) < 2.0  # the axis of the bottle is where the model says


def test_realtime_mode_keeps_pace_with_the_wall_clock(tmp_path):
    with SimSession(open_space_world(), SimSettings(realtime_factor=1.0), tmp_path) as sim:
        sim.adapter.connect()
        t0, wall0 = sim.adapter.state().time_s, time.monotonic()
        time.sleep(1.0)
        elapsed = sim.adapter.state().time_s - t0
        assert elapsed == pytest.approx(time.monotonic() - wall0, rel=0.25)


def test_the_adapter_is_a_robot_adapter(sim):
    assert isinstance(sim.adapter, SimRobotAdapter) and isinstance(sim.adapter, RobotAdapter)


def test_a_base_already_too_close_may_back_away_but_not_come_closer(tmp_path):
    wall_face = 3.0 - 0.05
    world = open_space_world(furniture=(), robot_start=(-1.2, wall_face - 0.225 - 0.02, 0.0))
    with SimSession(world, STEPPED, tmp_path) as sim:
        sim.adapter.connect()
        assert sim.adapter.move_to(0.0, 0.2, 0.0).blocked_by_obstacle
        away = sim.adapter.move_to(0.0, -0.3, 0.0)
        assert away.completed and not away.blocked_by_obstacle


def test_both_renderers_draw_the_same_scene(tmp_path):
    masks = {}
    for renderer in ("tiny", "egl"):
        settings = SimSettings(realtime_factor=0.0, renderer=renderer)
        with SimSession(generate_world(load_scenario(), 2), settings, tmp_path) as sim:
            if renderer == "egl" and not sim.world.use_egl:
                pytest.skip("pybullet's EGL renderer does not load on this machine")
            sim.adapter.connect()
            bottle = sim.truth.target_in_base()
            sim.adapter.move_to(0.0, 0.0, math.atan2(bottle[1], bottle[0]))
            frame = sim.adapter.camera_frame()
            masks[renderer] = sim.truth.last_segmentation()[2] & ((1 << 24) - 1)
            assert frame.image_rgb.std() > 10
    agree = np.mean(masks["tiny"] == masks["egl"])
    assert agree > 0.97  # the same bodies at the same pixels, up to edge rasterisation


def test_frames_can_be_taken_from_any_thread(sim):
    # pybullet's EGL renderer only draws from the thread that loaded it; the world routes renders there.
    import threading

    here = sim.adapter.camera_frame().image_rgb.astype(float)
    frames = []
    thread = threading.Thread(target=lambda: frames.append(sim.adapter.camera_frame()))
    thread.start()
    thread.join(timeout=30)
    assert frames and frames[0].image_rgb.std() > 5
    assert np.abs(frames[0].image_rgb.astype(float) - here).mean() < 1.0  # the same view, not a blank one


def test_the_camera_keeps_its_own_frame_rate_not_the_control_steps(sim):
    # 15 fps is not a whole number of 20 ms control steps: the frames still come 15 a second, each at the
    # first step on or after its slot, not one every 4 steps (12.5 fps).
    times = [sim.adapter.camera_frame().capture_time_s for _ in range(31)]
    assert times[-1] - times[0] == pytest.approx(2.0, abs=0.03)
    gaps = np.diff(times)
    assert gaps.min() >= 0.06 - 1e-9 and gaps.max() <= 0.08 + 1e-9
