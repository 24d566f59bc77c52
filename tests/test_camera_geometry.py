"""Pinhole camera, pixel + depth -> base point (thesis eq. 4.1-4.9) and back, for both cameras."""

from __future__ import annotations

import numpy as np
import pytest

from backend.errors import GeometryError, InvalidPixelError, PointBehindCameraError
from backend.geometry.camera import PinholeCamera
from backend.geometry.mapping import base_to_pixel, depth_of, pixel_range_to_base, pixel_to_base
from backend.geometry.transforms import rot_y, rot_z
from backend.kinematics.cameras import T_base_camera, default_camera_model

# naoqi_driver's calibrated top camera at 640x480 (facts sheet §2).
CALIBRATED_K_VGA = [[556.85, 0, 309.37], [0, 555.90, 230.59], [0, 0, 1]]
CALIBRATED_D = [-0.0545, 0.0692, -0.0024, -0.0011, 0.0]

HEAD_POSES = [
    {},
    {"HeadYaw": 0.6, "HeadPitch": 0.3},
    {"HeadYaw": -1.2, "HeadPitch": -0.5},
    {"HeadYaw": 0.3, "HeadPitch": 0.6, "HipPitch": -0.2, "KneePitch": 0.1, "HipRoll": 0.1},
]


def _grid(camera: PinholeCamera, step: int = 40) -> np.ndarray:
    u, v = np.meshgrid(np.arange(0, camera.width_px, step), np.arange(0, camera.height_px, step))
    return np.stack([u.ravel(), v.ravel()], axis=-1).astype(float)


def test_documented_fov_gives_the_documented_focal_lengths():
    camera = default_camera_model()
    assert (camera.fx_px, camera.fy_px) == pytest.approx((299.0, 299.3), abs=0.1)
    assert (camera.cx_px, camera.cy_px) == (159.5, 119.5)  # optical axis through the image centre


def test_scaling_the_resolution_keeps_every_viewing_ray():
    qvga = default_camera_model()
    vga = qvga.scaled_to(640, 480)
    pixels = _grid(qvga)
    assert vga.pixel_to_ray((pixels + 0.5) * 2 - 0.5) == pytest.approx(qvga.pixel_to_ray(pixels), abs=1e-12)


@pytest.mark.parametrize("calibrated", [False, True], ids=["fov", "calibrated-with-distortion"])
@pytest.mark.parametrize("camera_name", ["top", "bottom"])
@pytest.mark.parametrize("pose", range(len(HEAD_POSES)))
def test_pixel_to_base_and_back_returns_the_same_pixel(model, camera_name, pose, calibrated):
    camera = (
        PinholeCamera.from_calibration(640, 480, CALIBRATED_K_VGA, CALIBRATED_D).scaled_to(320, 240)
        if calibrated
        else default_camera_model()
    )
    T = T_base_camera(model, camera_name, HEAD_POSES[pose])
    pixels = _grid(camera)
    depths = np.linspace(0.3, 3.0, len(pixels))
    points = pixel_to_base(camera, T, pixels, depths)
    assert np.max(np.abs(base_to_pixel(camera, T, points) - pixels)) < 0.01
    assert depth_of(T, points) == pytest.approx(depths, abs=1e-9)


def test_a_point_ahead_of_the_top_camera_lands_where_the_documented_geometry_says(model):
    yaw, pitch = 0.4, 0.25
    # Documented chain: torso at (-2e-5, 0, 0.820) m, neck (-0.038, 0, 0.1699),
    # top camera (0.08601, 0, 0.16284) in the head.
    R_head = rot_z(yaw) @ rot_y(pitch)
    camera_position = np.array([-2e-5 - 0.038, 0, 0.820 + 0.1699]) + R_head @ np.array([0.08601, 0, 0.16284])
    forward, left = R_head[:, 0], R_head[:, 1]
    camera = default_camera_model()
    T = T_base_camera(model, "top", {"HeadYaw": yaw, "HeadPitch": pitch})

    on_axis = camera_position + 1.5 * forward
    assert base_to_pixel(camera, T, on_axis) == pytest.approx((camera.cx_px, camera.cy_px), abs=1e-6)
    # 10 cm to the robot's left at 1.5 m: fx * 0.1 / 1.5 pixels left of the centre.
    off_axis = on_axis + 0.1 * left
    assert base_to_pixel(camera, T, off_axis) == pytest.approx((camera.cx_px - camera.fx_px * 0.1 / 1.5, camera.cy_px))
    # And the way back: that pixel at that depth is that point.
    assert pixel_to_base(camera, T, base_to_pixel(camera, T, off_axis), 1.5) == pytest.approx(off_axis, abs=1e-9)


def test_the_bottom_camera_sees_the_floor_ahead_of_the_robot(model):
    camera = default_camera_model()
    T = T_base_camera(model, "bottom", {})
    centre = pixel_range_to_base(camera, T, (camera.cx_px, camera.cy_px), 10.0)
    # Pitched 40 degrees down from about 1.05 m: the axis meets the floor about 1.25 m ahead.
    direction = centre - T[:3, 3]
    hit = T[:3, 3] - direction * T[2, 3] / direction[2]
    assert hit[0] == pytest.approx(T[0, 3] + T[2, 3] / np.tan(np.radians(40)), abs=1e-6)
    assert hit[1] == pytest.approx(0.0, abs=1e-9)


def test_distortion_round_trips_through_undistortion():
    camera = PinholeCamera.from_calibration(640, 480, CALIBRATED_K_VGA, CALIBRATED_D)
    pixels = _grid(camera, 32)
    rays = camera.pixel_to_ray(pixels)
    assert camera.project(rays) == pytest.approx(pixels, abs=1e-6)


def test_deprojection_follows_thesis_equations_4_3_and_4_4():
    camera = PinholeCamera(320, 240, 300.0, 310.0, 160.0, 120.0)
    x, y, z = camera.deproject((220.0, 60.0), 2.0)
    assert (x, y, z) == pytest.approx(((220 - 160) * 2 / 300, (60 - 120) * 2 / 310, 2.0))


@pytest.mark.parametrize(
    "call",
    [
        lambda c: c.deproject((np.nan, 10.0), 1.0),
        lambda c: c.deproject((10.0, 10.0), np.inf),
        lambda c: c.deproject((10.0, 10.0), -0.5),
        lambda c: c.deproject_range((10.0, 10.0), 0.0),
        lambda c: c.pixel_to_ray((1.0, 2.0, 3.0)),
        lambda c: c.project((0.1, 0.2, np.nan)),
    ],
)
def test_bad_pixels_and_depths_are_refused(call):
    with pytest.raises(InvalidPixelError):
        call(default_camera_model())


def test_a_point_behind_the_camera_has_no_pixel():
    with pytest.raises(PointBehindCameraError):
        default_camera_model().project((0.0, 0.0, -1.0))


@pytest.mark.parametrize(
    "make",
    [
        lambda: PinholeCamera(0, 240, 300, 300, 160, 120),
        lambda: PinholeCamera(320, 240, -1, 300, 160, 120),
        lambda: PinholeCamera(320, 240, np.nan, 300, 160, 120),
        lambda: PinholeCamera.from_fov(320, 240, 190, 40),
        lambda: PinholeCamera.from_calibration(320, 240, np.eye(2)),
        lambda: T_base_camera(None, "depth", {}),
    ],
)
def test_impossible_cameras_are_refused(make):
    with pytest.raises(GeometryError):
        make()
