"""A dense depth map becomes the 3D view's point cloud: each sampled pixel back-projected along its ray,
placed with the camera and base pose of the frame's capture time."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from backend.app.live.feed import Topic
from backend.errors import DepthCloudError, DepthError
from backend.geometry.camera import PinholeCamera
from backend.geometry.transforms import apply, planar_transform
from backend.perception.depth import CalibratedDepth, SupportPlaneDepth
from backend.perception.depth_cloud import depth_cloud
from robot_adapters.interface import BasePose, CameraFrame

# Optical frame (x right, y down, z ahead) in a base frame (x ahead, z up), 1.1 m up.
T_BASE_CAMERA = np.array([[0.0, 0.0, 1.0, 0.05], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.1], [0.0, 0.0, 0.0, 1.0]])


AT_ORIGIN = BasePose(0.0, 0.0, 0.0)


def frame(pose: BasePose = AT_ORIGIN) -> CameraFrame:
    image = np.zeros((240, 320, 3), np.uint8)
    image[:, :, 0] = (np.arange(320) // 2).astype(np.uint8)[None, :]  # red tells the column
    return CameraFrame(
        camera="top",
        image_rgb=image,
        intrinsics=PinholeCamera(fx_px=300.0, fy_px=300.0, cx_px=159.5, cy_px=119.5, width_px=320, height_px=240),
        capture_time_s=3.0,
        joints_rad={},
        base_odometry=pose,
        T_base_camera=T_BASE_CAMERA,
    )


def test_a_flat_wall_two_metres_ahead_lands_two_metres_ahead_of_a_moved_and_turned_base():
    pose = BasePose(1.0, -0.5, math.pi / 2)
    cloud = depth_cloud(frame(pose), np.full((240, 320), 2.0), stride_px=4, max_range_m=4.0)
    assert cloud.points_odom_m.shape == (60 * 80, 3)
    T_odom_camera = planar_transform(1.0, -0.5, math.pi / 2) @ T_BASE_CAMERA
    in_camera = apply(np.linalg.inv(T_odom_camera), cloud.points_odom_m.astype(float))
    assert in_camera[:, 2] == pytest.approx(2.0, abs=1e-3)  # every point on the wall's plane
    centre = apply(T_odom_camera, np.array([0.0, 0.0, 2.0]))
    assert np.min(np.linalg.norm(cloud.points_odom_m - centre, axis=1)) < 0.02
    assert cloud.camera == "top" and cloud.capture_time_s == 3.0


def test_each_point_keeps_its_pixels_colour_and_bad_depths_are_left_out():
    depth = np.full((240, 320), 1.5)
    depth[:, :160] = np.nan  # the left half unknown
    depth[:120, 160:] = 9.0  # the top right beyond range
    cloud = depth_cloud(frame(), depth, stride_px=1, max_range_m=4.0)
    assert len(cloud.points_odom_m) == 120 * 160
    assert np.all(np.isfinite(cloud.points_odom_m))
    assert cloud.colors_rgb[:, 0].min() >= 80  # only the right half's columns
    # Right of the image is the robot's right (negative y).
    assert np.all(cloud.points_odom_m[:, 1] < 0)


def test_a_depth_map_of_the_wrong_size_or_a_bad_sampling_is_refused():
    with pytest.raises(DepthCloudError, match="depth map is"):
        depth_cloud(frame(), np.ones((120, 160)), stride_px=4, max_range_m=4.0)
    with pytest.raises(DepthCloudError, match="stride_px"):
        depth_cloud(frame(), np.ones((240, 320)), stride_px=0, max_range_m=4.0)


class FlatDense:
    """A dense estimator stand-in with a known map (the model itself is tested in test_learned_perception)."""

    name = "flat"

    def dense(self, _frame):
        return np.full((240, 320), 2.0, np.float32)

    def estimate(self, *_args):
        raise NotImplementedError


def test_a_calibration_scales_and_offsets_each_pixels_ray_distance_in_the_dense_map():
    f = frame()
    calibrated = CalibratedDepth(FlatDense(), scale=1.1, offset_m=0.05).dense(f)
    assert calibrated[120, 160] == pytest.approx(2.0 * 1.1 + 0.05, abs=1e-3)  # on the axis: Z is the distance
    corner_ray = math.sqrt(1.0 + (159.5 / 300.0) ** 2 + (119.5 / 300.0) ** 2)
    assert calibrated[0, 0] == pytest.approx(2.0 * 1.1 + 0.05 / corner_ray, abs=1e-3)


def test_an_estimator_that_measures_the_target_only_has_no_dense_map():
    calibrated = CalibratedDepth(SupportPlaneDepth(0.75, 1.0, 0.01))
    assert not calibrated.has_dense
    with pytest.raises(DepthError, match="no dense depth map"):
        calibrated.dense(frame())


@pytest.mark.slow
def test_the_app_publishes_the_simulated_cameras_dense_depth_as_a_cloud_for_the_3d_view(tmp_path):
    pytest.importorskip("transformers")
    from backend.app.live.runtime import AppRuntime
    from backend.config import Settings
    from tests.support.tiny_models import tiny_depth_anything

    settings = Settings()
    perception = settings.perception.model_copy(
        update={
            "detector": "sim-oracle",
            "depth_top": "depth-anything-v2",
            "depth_anything_model_dir": str(tiny_depth_anything(tmp_path / "dav2")),
            "depth_anything_max_depth_top_m": 3.0,
        }
    )
    app = settings.app.model_copy(update={"depth_cloud_rate_hz": 5.0, "bus_enabled": False})
    runtime = AppRuntime(settings.model_copy(update={"perception": perception, "app": app}), robot="sim")
    clouds = []
    runtime.feed.subscribe(Topic.CLOUD, clouds.append)
    runtime.open()
    try:
        deadline = time.monotonic() + 60
        while not clouds and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        runtime.close()
    assert clouds, "no cloud within a minute"
    cloud = clouds[0]
    assert cloud.camera == "top"
    assert 0 < len(cloud.points_odom_m) <= 60 * 80 and cloud.colors_rgb.shape == cloud.points_odom_m.shape
    # The robot stands still at its odometry origin: the frame's camera pose places the points.
    T_odom_camera = np.asarray(runtime.loops.latest_frame.info.T_base_camera)
    in_camera = apply(np.linalg.inv(T_odom_camera), cloud.points_odom_m.astype(float))
    assert np.all(in_camera[:, 2] > 0) and np.all(in_camera[:, 2] <= 3.0 + 1e-3)  # ahead, within max depth


@pytest.mark.slow
def test_a_missing_depth_model_folder_leaves_the_app_serving_frames_without_a_cloud(tmp_path, caplog):
    from backend.app.live.runtime import AppRuntime
    from backend.config import Settings

    settings = Settings()
    perception = settings.perception.model_copy(
        update={"detector": "sim-oracle", "depth_top": "depth-anything-v2", "depth_anything_model_dir": str(tmp_path)}
    )
    app = settings.app.model_copy(update={"depth_cloud_rate_hz": 5.0, "bus_enabled": False})
    runtime = AppRuntime(settings.model_copy(update={"perception": perception, "app": app}), robot="sim")
    topics: list[str] = []
    runtime.feed.subscribe(tuple(Topic), lambda topic, _message: topics.append(topic))
    runtime.open()
    try:
        time.sleep(2.0)
    finally:
        runtime.close()
    assert "frame" in topics and "cloud" not in topics
    assert any("no depth cloud" in r.getMessage() and "config.json" in r.getMessage() for r in caplog.records)
