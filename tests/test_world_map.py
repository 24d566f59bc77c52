"""The world map: looks add, fuse, forget and re-anchor what the robot perceived, in the odometry frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backend.config import MappingSettings
from backend.errors import MapError
from backend.geometry.camera import PinholeCamera
from backend.geometry.transforms import planar_transform
from backend.mapping.looks import seen_in_look
from backend.mapping.world_map import MapSnapshot, SeenObject, WorldMap
from backend.perception.depth import DepthEstimate
from backend.perception.detection import Detection
from backend.perception.support_plane import SupportPlane
from robot_adapters.interface import BasePose, CameraFrame

# The camera's optical axes in the base frame: looking along +x (z), right is -y (x), down is -z (y).
OPTICAL_IN_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def frame_at(x_m: float = 0.0, y_m: float = 0.0, theta_rad: float = 0.0, time_s: float = 1.0) -> CameraFrame:
    """A frame from a camera 1.2 m up, looking level along the base's heading, the base at (x, y, theta)."""
    T_base_camera = np.eye(4)
    T_base_camera[:3, :3] = OPTICAL_IN_BASE
    T_base_camera[:3, 3] = (0.0, 0.0, 1.2)
    return CameraFrame(
        camera="top",
        image_rgb=np.zeros((240, 320, 3), np.uint8),
        intrinsics=PinholeCamera.from_fov(320, 240, 55.2, 44.3),
        capture_time_s=time_s,
        joints_rad={},
        base_odometry=BasePose(x_m, y_m, theta_rad),
        T_base_camera=T_base_camera,
    )


def bottle(x: float, y: float, z: float = 1.0, sigma: float = 0.02, target: bool = False) -> SeenObject:
    return SeenObject("Bottle", 0.6, np.array([x, y, z]), sigma, target)


def test_a_detection_far_from_everything_mapped_is_a_new_object():
    world = WorldMap()
    ids = world.observe(frame_at(), [bottle(1.5, 0.0), bottle(1.5, 0.5)])
    assert len(set(ids)) == 2 and len(world.objects) == 2


def test_looks_of_one_object_fuse_by_inverse_variance_and_shrink_its_uncertainty():
    world = WorldMap()
    (first,) = world.observe(frame_at(time_s=1.0), [bottle(1.50, 0.0, sigma=0.04)])
    (again,) = world.observe(frame_at(time_s=2.0), [bottle(1.56, 0.0, sigma=0.02)])
    obj = world.objects[first]
    assert again == first and obj.looks == 2 and obj.last_seen_s == 2.0
    # weights 1/0.04^2 and 1/0.02^2 = 1 : 4
    assert obj.point_odom_m[0] == pytest.approx((1.50 + 4 * 1.56) / 5)
    assert obj.uncertainty_m == pytest.approx((0.04**-2 + 0.02**-2) ** -0.5)


def test_objects_of_another_label_are_never_merged():
    world = WorldMap()
    world.observe(frame_at(), [bottle(1.5, 0.0)])
    world.observe(frame_at(), [SeenObject("Mug", 0.5, np.array([1.5, 0.02, 1.0]), 0.02)])
    assert sorted(o.label for o in world.objects.values()) == ["Bottle", "Mug"]


def test_the_gate_widens_with_the_uncertainties():
    world = WorldMap(MappingSettings(gate_m=0.1))
    world.observe(frame_at(), [bottle(1.5, 0.0, sigma=0.2)])  # a far, rough look
    world.observe(frame_at(), [bottle(1.9, 0.0, sigma=0.05)])  # 0.4 m away: within 3 sigma of both
    assert len(world.objects) == 1


def test_an_object_in_view_that_is_not_seen_again_is_forgotten_after_enough_looks():
    world = WorldMap(MappingSettings(forget_after_misses=3))
    (oid,) = world.observe(frame_at(), [bottle(1.5, 0.0, z=1.0)])
    world.observe(frame_at(), [])
    world.observe(frame_at(), [])
    assert world.objects[oid].misses == 2
    world.observe(frame_at(), [])
    assert oid not in world.objects


def test_an_object_the_look_detected_but_did_not_measure_is_not_missed():
    world = WorldMap(MappingSettings(forget_after_misses=1))
    (oid,) = world.observe(frame_at(), [bottle(1.5, 0.0, z=1.0)])
    u, v = frame_at().image_px(np.array([1.5, 0.0, 1.0]))
    around = (u - 10, v - 20, u + 10, v + 20)
    world.observe(frame_at(), [], boxes=[Detection("bottle", 0.5, around)])  # labels match case-blind
    assert world.objects[oid].misses == 0
    world.observe(frame_at(), [], boxes=[Detection("Mug", 0.5, around)])  # a mug there is not the bottle
    assert oid not in world.objects


def test_a_look_elsewhere_or_from_too_far_says_nothing_about_an_object():
    world = WorldMap(MappingSettings(forget_after_misses=1, expect_seen_within_m=2.5))
    (behind,) = world.observe(frame_at(), [bottle(-1.5, 0.0)])  # behind the camera
    (far,) = world.observe(frame_at(), [bottle(4.0, 0.0)])  # beyond the detector's range
    (aside,) = world.observe(frame_at(), [bottle(0.5, 1.5)])  # out of the image, to the left
    world.observe(frame_at(), [])
    assert {behind, far, aside} <= set(world.objects)
    # Turned round to face the one behind, the robot should see it: one miss forgets it here.
    world.observe(frame_at(theta_rad=math.pi), [])
    assert behind not in world.objects


def test_seeing_an_object_again_clears_its_misses():
    world = WorldMap(MappingSettings(forget_after_misses=2))
    (oid,) = world.observe(frame_at(), [bottle(1.5, 0.0)])
    world.observe(frame_at(), [])
    world.observe(frame_at(), [bottle(1.5, 0.01)])
    world.observe(frame_at(), [])
    assert world.objects[oid].misses == 1


def test_one_object_at_a_time_is_the_target_and_the_operator_can_pick_another():
    world = WorldMap()
    a, b = world.observe(frame_at(), [bottle(1.5, 0.0, target=True), bottle(1.5, 0.6)])
    assert world.target is not None and world.target.object_id == a
    world.set_target(b)
    assert [o.object_id for o in world.objects.values() if o.is_target] == [b]
    with pytest.raises(MapError):
        world.set_target(999)


def test_reanchoring_moves_every_object_obstacle_and_edge_with_the_correction():
    world = WorldMap()
    (oid,) = world.observe(frame_at(), [bottle(1.5, 0.0)])
    world.add_obstacle((1.0, -0.5), "security distance", 1.0)
    world.measure_surface(0.76, 0.01, (1.2, 0.0, 0.76), (0.0, 1.0, 0.0), [(1.2, -0.3, 0.76), (1.6, 0.4, 0.76)])
    correction = planar_transform(0.1, 0.0, math.pi / 2)
    world.reanchor(correction)
    assert world.objects[oid].point_odom_m == pytest.approx([0.1, 1.5, 1.0], abs=1e-9)  # turned, then moved
    assert world.obstacles[0].point_odom_m == pytest.approx([0.6, 1.0], abs=1e-9)
    assert world.surface is not None and world.surface.edge_direction_odom == pytest.approx([-1.0, 0.0, 0.0])
    assert world.surface.seen_min_xy_m == pytest.approx([-0.3, 1.2]) and world.surface.seen_max_xy_m == pytest.approx(
        [0.4, 1.6]
    )


def test_the_surface_keeps_what_a_new_measurement_does_not_say_and_grows_its_extent():
    world = WorldMap()
    world.measure_surface(0.75, 0.02, (1.2, 0.0, 0.75), (0.0, 2.0, 0.0), [(1.2, -0.1, 0.75)])
    world.measure_surface(0.76, 0.01, seen_points_odom_m=[(1.5, 0.3, 0.76)])
    s = world.surface
    assert s is not None and s.height_m == 0.76 and s.edge_direction_odom == pytest.approx([0.0, 1.0, 0.0])
    assert s.seen_min_xy_m == pytest.approx([1.2, -0.1]) and s.seen_max_xy_m == pytest.approx([1.5, 0.3])


def test_obstacle_points_close_together_are_one_and_the_oldest_go_past_the_cap():
    world = WorldMap(MappingSettings(max_obstacles=3, obstacle_merge_m=0.05))
    world.add_obstacle((1.0, 0.0), "security distance", 1.0)
    world.add_obstacle((1.02, 0.0), "security distance", 2.0)
    assert len(world.obstacles) == 1 and world.obstacles[0].time_s == 2.0
    for i in range(4):
        world.add_obstacle((2.0 + i, 0.0), "collision", 3.0 + i)
    assert [o.point_odom_m[0] for o in world.obstacles] == [3.0, 4.0, 5.0]


@pytest.mark.parametrize(
    "bad",
    [
        lambda w: w.observe(frame_at(), [bottle(math.nan, 0.0)]),
        lambda w: w.observe(frame_at(), [bottle(1.0, 0.0, sigma=0.0)]),
        lambda w: w.observe(frame_at(time_s=math.inf), []),
        lambda w: w.add_obstacle((math.inf, 0.0), "x", 1.0),
        lambda w: w.measure_surface(math.nan, 0.01),
        lambda w: w.measure_surface(0.7, 0.01, (1.0, 0.0, 0.7), (0.0, 0.0, 0.0)),
        lambda w: w.reanchor(np.full((4, 4), np.nan)),
    ],
)
def test_bad_input_is_refused_and_changes_nothing(bad):
    world = WorldMap()
    world.observe(frame_at(), [bottle(1.5, 0.0)])
    before = world.snapshot()
    with pytest.raises(MapError):
        bad(world)
    assert world.snapshot() == before


def test_a_snapshot_is_json_that_reads_back_the_same():
    world = WorldMap()
    world.observe(frame_at(time_s=3.0), [bottle(1.5, 0.0, target=True)])
    world.add_obstacle((1.0, -0.5), "security distance", 3.0)
    world.measure_surface(0.76, 0.01)
    snap = world.snapshot()
    assert MapSnapshot.model_validate_json(snap.model_dump_json()) == snap
    assert snap.objects[0].is_target and snap.surface is not None and snap.time_s == 3.0


# -- what one planner look adds ---------------------------------------------------------------------------


def test_a_look_maps_its_target_once_its_look_alikes_and_with_a_measured_table_the_other_objects():
    frame = frame_at(x_m=1.0, theta_rad=math.pi / 2)  # odometry (1, 0), facing +y
    target = Detection("Bottle", 0.8, (150.0, 100.0, 170.0, 160.0))
    rescored = Detection("Bottle", 0.6, (150.5, 100.0, 170.0, 160.5))  # the detector's own copy of the target
    alike = Detection("Bottle", 0.5, (40.0, 100.0, 60.0, 160.0))
    mug = Detection("Mug", 0.5, (250.0, 140.0, 280.0, 170.0))  # below the horizon: its foot meets the table
    at = DepthEstimate(np.array([1.5, 0.0, 0.85]), 1.5, 0.02, "fused")
    other = DepthEstimate(np.array([1.5, 0.6, 0.85]), 1.6, 0.03, "fused")
    table = SupportPlane(0.0)

    seen = seen_in_look(
        frame, [target, rescored, alike, mug], target, at, False, [(target, at), (alike, other)], table, 0.3
    )
    assert [(s.label, s.is_target) for s in seen] == [("Bottle", True), ("Bottle", False)]  # no plane yet: no mug
    assert seen[0].point_odom_m == pytest.approx([1.0, 1.5, 0.85])  # base (1.5, 0) -> odometry, turned a quarter

    table.measure(0.76, 0.005)
    seen = seen_in_look(frame, [target, rescored, mug], target, at, True, [(target, at)], table, 0.3)
    assert [(s.label, s.is_target) for s in seen] == [("Bottle", False), ("Mug", False)]  # refused: not the target
    assert seen[1].point_odom_m[2] > 0.76  # on the table, half its height up
