"""Frames are paired with the robot's state at their capture: the history, the clock, and over libqi."""

from __future__ import annotations

import math
import time

import pytest

from robot_adapters.naoqi.frame_timing import RobotClock, StateHistory, StateSample


def sample(t: float, yaw: float, x: float = 0.0, theta: float = 0.0) -> StateSample:
    return StateSample(t, {"HeadYaw": yaw}, (x, 0.0, theta))


def test_the_state_between_two_samples_is_interpolated():
    history = StateHistory()
    history.add(sample(1.0, 0.0, x=0.0))
    history.add(sample(1.1, 0.2, x=0.05))
    mid = history.at(1.05)
    assert mid.joints_rad["HeadYaw"] == pytest.approx(0.1)
    assert mid.pose[0] == pytest.approx(0.025)


def test_a_heading_is_interpolated_the_short_way_round():
    history = StateHistory()
    history.add(sample(0.0, 0.0, theta=math.pi - 0.1))
    history.add(sample(1.0, 0.0, theta=-math.pi + 0.1))
    assert abs(history.at(0.5).pose[2]) == pytest.approx(math.pi, abs=1e-9)


def test_a_moment_the_history_does_not_cover_has_no_state():
    history = StateHistory(span_s=1.0)
    assert history.at(0.0) is None
    for t in (0.0, 0.5, 1.0, 1.5, 2.0):
        history.add(sample(t, t))
    assert history.at(0.2) is None  # aged out
    assert history.at(2.5) is None  # not yet seen
    assert history.at(1.75).joints_rad["HeadYaw"] == pytest.approx(1.75)


def test_a_late_sample_does_not_break_the_time_order():
    history = StateHistory()
    history.add(sample(1.0, 1.0))
    history.add(sample(0.5, 9.0))
    assert history.at(1.0).joints_rad["HeadYaw"] == 1.0


def test_the_robot_clock_maps_stamps_onto_ours_less_the_pipeline_delay():
    """Robot clock 100 s ahead; images arrive 60 ms (pipeline) to 120 ms after capture."""
    clock = RobotClock(pipeline_latency_s=0.06)
    for i, extra in enumerate((0.03, 0.0, 0.05, 0.01)):
        capture_local = 10.0 + i
        clock.observe(capture_local + 0.06 + extra, capture_local + 100.0)
    assert clock.capture_time(115.0) == pytest.approx(15.0, abs=1e-9)


@pytest.mark.slow
def test_a_frame_taken_while_the_head_turns_carries_the_angle_at_its_capture_not_at_its_arrival():
    pytest.importorskip("qi")
    from backend.config import NaoqiSettings
    from robot_adapters.naoqi.adapter import NaoqiRobotAdapter
    from tests.support.virtual_pepper import virtual_pepper

    with virtual_pepper() as (_, url):
        robot = NaoqiRobotAdapter(url, settings=NaoqiSettings(call_timeout_s=2.0))
        robot.connect()
        try:
            robot.wake_up()
            robot.select_camera("top")
            robot.camera_frame()
            robot.interpolate_angles(["HeadYaw"], [-1.0], 1.0)
            speed = 0.05 * 7.33  # a twentieth of HeadYaw's top speed, rad/s
            robot.set_angles(["HeadYaw"], [1.0], 0.05)
            time.sleep(0.2)  # up to speed (within the watchdog's 0.4 s)
            lags = []
            for _ in range(8):
                frame = robot.camera_frame()
                now = robot.state()
                if now.joints_rad["HeadYaw"] > 0.9:
                    break
                lags.append(now.joints_rad["HeadYaw"] - frame.joints_rad["HeadYaw"])
                assert frame.capture_time_s < now.time_s
            assert len(lags) >= 4
            # Read after the image arrived, the angle would be the current one (lag ~0); paired at the capture,
            # it is at least the pipeline delay (60 ms) behind.
            assert min(lags) >= 0.5 * speed * 0.06, lags
            assert max(lags) <= speed * 0.5, lags
        finally:
            robot.close()
