"""Depth without learned weights: the support plane and two views, checked against the simulator's truth."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from backend.config import SimSettings
from backend.errors import DepthError
from backend.perception.depth import (
    TARGET_HEIGHT_FRACTION,
    CalibratedDepth,
    FusedDepth,
    Observation,
    SupportPlaneDepth,
    TwoViewDepth,
)
from backend.perception.detection import Detection
from backend.perception.oracles import SegmentationDetector
from backend.perception.support_plane import SupportPlane
from robot_adapters.sim.scenario import generate_world
from robot_adapters.sim.session import SimSession
from tests.support.grasp_sim import DATASHEET_SCENARIO


@pytest.fixture(scope="module", params=[0.6, 1.2, 1.8], ids=lambda d: f"{d}m")
def look(request, tmp_path_factory):
    """A frame of the bottle from `distance` m, its oracle box, and the truth to compare with."""
    world = generate_world(DATASHEET_SCENARIO, 1)
    bx, by, _ = world.target.position_m
    world = dataclasses.replace(world, robot_start=(bx - request.param, by + 0.1, 0.0))  # the table faces -x
    with SimSession(world, SimSettings(realtime_factor=0.0), tmp_path_factory.mktemp("assets")) as sim:
        adapter, truth = sim.adapter, sim.truth
        adapter.connect()
        bottle = truth.target_in_base()
        adapter.move_to(0.0, 0.0, math.atan2(bottle[1], bottle[0]))
        pitch = math.atan2(1.15 - world.table.height_m, request.param)
        adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [0.0, pitch], 0.5)
        frames = []
        for step in range(2):
            frame = adapter.camera_frame()
            detections = SegmentationDetector(truth).detect(frame.image_rgb)
            frames.append((frame, detections[0], truth.target_point_in_base(TARGET_HEIGHT_FRACTION)))
            if step == 0:
                adapter.move_to(0.0, 0.12, 0.0)  # a sideways step for the second view
        yield frames, world


def test_the_support_plane_gives_the_bottle_within_two_centimetres(look):
    frames, world = look
    frame, detection, truth_point = frames[0]
    estimate = SupportPlaneDepth(world.table.height_m).estimate(frame, detection)
    # Exact pose and plane: what is left is the object's shape (a rounded base, a narrower foot).
    assert np.linalg.norm(estimate.point_base_m - truth_point) < 0.02
    assert estimate.object_height_m == pytest.approx(world.target.height_m, abs=0.01)
    assert 0 < estimate.uncertainty_m < 0.1


def test_two_views_give_the_bottle_and_measure_the_table(look):
    frames, world = look
    (first, first_box, _), (second, second_box, truth_point) = frames
    estimate = TwoViewDepth().estimate(second, second_box, [Observation(first, first_box)])
    # A 12 cm baseline at up to 1.8 m: the error grows with range, as its uncertainty says.
    assert np.linalg.norm(estimate.point_base_m - truth_point) < max(0.03, 1.5 * estimate.uncertainty_m)
    assert estimate.uncertainty_m < 0.25
    assert estimate.support_height_m == pytest.approx(world.table.height_m, abs=0.03)


def test_one_view_is_not_enough_for_two_view_depth(look):
    frames, _ = look
    frame, box, _ = frames[0]
    with pytest.raises(DepthError, match="move the base"):
        TwoViewDepth().estimate(frame, box, [Observation(frame, box)])


def test_a_plane_the_ray_cannot_meet_is_a_clear_error(look):
    frames, _ = look
    frame, box, _ = frames[0]
    with pytest.raises(DepthError, match="behind"):
        SupportPlaneDepth(2.0).estimate(frame, box)  # a "table" above the camera
    x0, _, x1, y1 = box.box_xyxy_px
    flat = Detection("Bottle", 1.0, (x0, y1, x1, y1))  # no height at all
    with pytest.raises(DepthError, match="top"):
        SupportPlaneDepth(0.7).estimate(frame, flat)
    with pytest.raises(DepthError, match="height"):
        SupportPlaneDepth(math.nan)


def test_the_ground_truth_oracle_is_exact_and_can_be_noisy(tmp_path):
    from backend.perception.oracles import GroundTruthDepth

    world = generate_world(DATASHEET_SCENARIO, 2)
    bx, by, _ = world.target.position_m
    world = dataclasses.replace(world, robot_start=(bx - 1.0, by, 0.0))
    with SimSession(world, SimSettings(realtime_factor=0.0), tmp_path) as sim:
        sim.adapter.connect()
        frame = sim.adapter.camera_frame()
        box = Detection("Bottle", 1.0, (0.0, 0.0, 10.0, 10.0))
        exact = GroundTruthDepth(sim.truth).estimate(frame, box)
        noisy = [GroundTruthDepth(sim.truth, noise_m=0.05, seed=s).estimate(frame, box).distance_m for s in range(20)]
        assert exact.distance_m == pytest.approx(np.linalg.norm(exact.point_base_m - frame.T_base_camera[:3, 3]))
        assert 0.01 < np.std(np.array(noisy) - exact.distance_m) < 0.1


def test_fused_depth_is_no_worse_than_its_better_half_and_measures_the_table(look):
    frames, world = look
    (first, first_box, _), (second, second_box, truth_point) = frames
    support = SupportPlane(0.0)  # only the floor is assumed at first
    fused = FusedDepth(support)
    estimate = fused.estimate(second, second_box, [Observation(first, first_box)])
    two_view = TwoViewDepth().estimate(second, second_box, [Observation(first, first_box)])
    assert np.linalg.norm(estimate.point_base_m - truth_point) <= max(
        0.02, np.linalg.norm(two_view.point_base_m - truth_point) * 1.2
    )
    assert estimate.uncertainty_m <= two_view.uncertainty_m + 1e-9
    # The floor was wrong for a bottle on a table: the look measured the table, for the plane's owner to add.
    assert estimate.support_height_m == pytest.approx(world.table.height_m, abs=0.03)
    assert support.height_m == 0.0, "an estimator reads the shared plane; it does not change it"
    support.measure(estimate.support_height_m, estimate.uncertainty_m)
    if support.measured:
        assert fused.support_height_m == pytest.approx(world.table.height_m, abs=0.03)


def test_fused_depth_falls_back_to_the_plane_with_one_look_and_fails_only_when_both_fail(look):
    frames, world = look
    frame, box, truth_point = frames[0]
    support = SupportPlane(0.0)
    support.measure(world.table.height_m, 0.01)
    fused = FusedDepth(support)
    alone = fused.estimate(frame, box)
    assert alone.method == "support-plane"
    assert np.linalg.norm(alone.point_base_m - truth_point) < 0.02
    with pytest.raises(DepthError, match="fused depth: two-view depth: no earlier look"):
        FusedDepth(2.0).estimate(frame, box, [Observation(frame, box)])


def test_a_calibration_rescales_the_distance_along_the_same_ray(look):
    frames, world = look
    frame, box, _ = frames[0]
    plane = SupportPlaneDepth(world.table.height_m)
    raw = plane.estimate(frame, box)
    calibrated = CalibratedDepth(plane, scale=1.1, offset_m=-0.02).estimate(frame, box)
    assert calibrated.distance_m == pytest.approx(1.1 * raw.distance_m - 0.02)
    camera = frame.T_base_camera[:3, 3]
    direction = (raw.point_base_m - camera) / raw.distance_m
    assert (calibrated.point_base_m - camera) / calibrated.distance_m == pytest.approx(direction)
    with pytest.raises(DepthError, match="positive scale"):
        CalibratedDepth(plane, scale=0.0)
    with pytest.raises(DepthError, match="does not fit"):
        CalibratedDepth(plane, scale=1.0, offset_m=-10.0).estimate(frame, box)


def test_the_support_plane_is_assumed_until_measured_and_fuses_its_measurements():
    plane = SupportPlane(0.0, trust_m=0.03)
    assert (plane.height_m, plane.measured) == (0.0, False) and plane.uncertainty_m == math.inf
    plane.measure(0.74, 0.05)  # one loose look: not yet to be trusted
    assert plane.height_m == pytest.approx(0.74) and not plane.measured
    plane.measure(0.72, 0.01)
    assert plane.measured and 0.72 < plane.height_m < 0.722  # the better look weighs 25 times more
    for bad in (math.nan, -0.1, math.inf):
        plane.measure(bad, 0.01)  # no measurement: nothing changes
    assert 0.72 < plane.height_m < 0.722
    copy = plane.with_measurement(0.9, 0.01)
    assert copy.height_m > plane.height_m and 0.72 < plane.height_m < 0.722  # the copy alone moved
    plane.reset()
    assert plane.height_m == 0.0 and not plane.measured
    with pytest.raises(DepthError):
        SupportPlane(math.nan)
