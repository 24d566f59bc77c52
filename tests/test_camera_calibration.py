"""Camera calibration with OpenCV: boards found in views, K and distortion fitted, the robot's camera file
written and read back, and the simulated robot's real (off-nominal) camera recovered from its own views."""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from backend.config import CameraCalibrationSettings, load_settings
from backend.errors import CalibrationError, InvalidImageError
from backend.geometry.camera import PinholeCamera
from backend.geometry.camera_file import CameraCalibration, load_camera_file, save_camera_calibration
from backend.perception.camera_calibration import (
    Board,
    calibrate,
    find_board,
    read_board_images,
    write_camera_file_setting,
)
from backend.util.images import PNG_MAGIC, declared_size_wh
from robot_adapters.sim.board import chessboard_texture
from robot_adapters.sim.lens import lens_map, through_lens, true_intrinsics
from robot_adapters.sim.scenario import TrueCamera, generate_world, load_scenario

NOMINAL_VGA = PinholeCamera.from_fov(640, 480, 56.3, 43.7)
BOARD = Board(9, 6, 0.025)


def synthetic_views(camera: PinholeCamera, count: int = 12) -> list[np.ndarray]:
    """The board drawn through `camera` (OpenCV's own projection) from `count` poses."""
    rng = np.random.default_rng(4)
    texture = chessboard_texture(BOARD.columns, BOARD.rows)
    views = []
    for _ in range(count):
        rvec = rng.uniform(-0.45, 0.45, 3) * np.array([1, 1, 0.3])
        tvec = np.array([rng.uniform(-0.12, 0.0), rng.uniform(-0.1, 0.0), rng.uniform(0.45, 0.65)])
        # Texture pixel (col, row) -> board point; one square is 48 texels, the first inner corner at 2 squares.
        rows, cols = np.mgrid[0 : camera.height_px, 0 : camera.width_px]
        pixels = np.stack([cols.ravel(), rows.ravel()], axis=-1).astype(np.float64).reshape(-1, 1, 2)
        rays = cv2.undistortPoints(pixels, camera.K, np.array(camera.distortion)).reshape(-1, 2)
        R, _ = cv2.Rodrigues(rvec)
        normal, origin = R[:, 2], tvec
        directions = np.hstack([rays, np.ones((len(rays), 1))])
        depth = (normal @ origin) / (directions @ normal)
        points = directions * depth[:, None] - origin
        local = points @ R  # board frame
        u = np.clip((local[:, 0] / BOARD.square_m + 2) * 48, 0, texture.shape[1] - 1).astype(int)
        v = np.clip((local[:, 1] / BOARD.square_m + 2) * 48, 0, texture.shape[0] - 1).astype(int)
        views.append(texture[v, u].reshape(camera.height_px, camera.width_px, 3))
    return views


def test_a_board_is_parsed_from_its_corner_counts_and_odd_ones_are_refused():
    assert Board.parse("9x6", 0.025) == Board(9, 6, 0.025)
    for bad in ("9x9", "2x5", "9by6", "99x6", ""):
        with pytest.raises(CalibrationError):
            Board.parse(bad, 0.025)
    with pytest.raises(CalibrationError, match="square"):
        Board.parse("9x6", math.nan)


def test_the_intrinsics_of_an_ideal_camera_come_back_from_its_views():
    truth = PinholeCamera(640, 480, 560.0, 556.0, 327.0, 231.0, (-0.1, 0.03, 0.0, 0.0, 0.0))
    report = calibrate(synthetic_views(truth), BOARD)
    c = report.camera
    assert c.fx_px == pytest.approx(truth.fx_px, rel=0.01) and c.fy_px == pytest.approx(truth.fy_px, rel=0.01)
    assert abs(c.cx_px - truth.cx_px) < 2 and abs(c.cy_px - truth.cy_px) < 2
    assert report.rms_px < 0.5 and len(report.view_errors_px) == len(report.views_used)


def test_too_few_views_with_the_board_say_how_to_take_better_ones():
    blank = [np.full((480, 640, 3), 128, np.uint8)] * 8
    with pytest.raises(CalibrationError, match="found in 0 of 8 views"):
        calibrate(blank, BOARD)


def test_the_camera_file_round_trips_and_keeps_the_other_camera(tmp_path):
    file = tmp_path / "cameras.json"
    top = CameraCalibration(PinholeCamera(640, 480, 560.0, 556.0, 327.0, 231.0, (-0.1, 0.03, 0, 0, 0)), 0.2, 14, 1.0)
    bottom = CameraCalibration(PinholeCamera(640, 480, 600.0, 601.0, 320.0, 240.0), 0.3, 12, 2.0)
    save_camera_calibration(file, "sim", "top", top)
    save_camera_calibration(file, "sim", "bottom", bottom)
    assert load_camera_file(file) == {"top": top, "bottom": bottom}


@pytest.mark.parametrize(
    "content",
    [
        "not json",
        json.dumps({"format": 2, "cameras": {}}),
        json.dumps({"format": 1, "cameras": {"side": {}}}),
        json.dumps({"format": 1, "cameras": {"top": {"width_px": 640}}}),
        json.dumps(
            {
                "format": 1,
                "cameras": {
                    "top": {
                        "width_px": 640,
                        "height_px": 480,
                        "fx_px": "NaN",
                        "fy_px": 1,
                        "cx_px": 1,
                        "cy_px": 1,
                        "distortion": [0, 0, 0, 0, 0],
                        "rms_px": 0.1,
                        "views": 3,
                        "calibrated_wall_s": 0,
                    }
                },
            }
        ),
    ],
)
def test_a_malformed_camera_file_is_a_clear_error(tmp_path, content):
    file = tmp_path / "cameras.json"
    file.write_text(content)
    with pytest.raises(CalibrationError, match="cameras.json"):
        load_camera_file(file)


def test_photographs_are_read_from_inside_their_folder_only(tmp_path):
    folder = tmp_path / "views"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), np.zeros((48, 64, 3), np.uint8))
    assert [i.shape for i in read_board_images(folder)] == [(48, 64)]  # grey
    outside = tmp_path / "secret.png"
    cv2.imwrite(str(outside), np.zeros((8, 8, 3), np.uint8))
    os.symlink(outside, folder / "b.png")
    with pytest.raises(CalibrationError, match="not a plain file inside"):
        read_board_images(folder)
    (folder / "b.png").unlink()
    (folder / "c.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(CalibrationError, match="c.png"):
        read_board_images(folder)


# -- photographs: checked from their headers, decoded one at a time, large ones searched shrunk ----------

# Runs the CLI in a child and reports its peak memory: RUSAGE_CHILDREN counts only this wrapper's one child.
PEAK_MEMORY_OF_CLI = """
import json, resource, subprocess, sys
run = subprocess.run([sys.executable, "-m", "backend.cli", *sys.argv[1:]], capture_output=True, text=True)
peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
print(json.dumps({"rc": run.returncode, "stderr": run.stderr, "peak_mb": peak_mb}))
"""


def one_colour_pngs(folder: Path, count: int, width_px: int, height_px: int) -> Path:
    """`count` copies of one one-colour PNG (they compress to a few hundred bytes per megapixel)."""
    folder.mkdir()
    cv2.imwrite(str(folder / "view00.png"), np.full((height_px, width_px, 3), (40, 120, 200), np.uint8))
    for index in range(1, count):
        shutil.copy(folder / "view00.png", folder / f"view{index:02d}.png")
    return folder


def peak_memory_of_calibrating(folder: Path) -> dict:
    command = [sys.executable, "-c", PEAK_MEMORY_OF_CLI, "calibrate", "camera", "--images", str(folder)]
    return json.loads(subprocess.run(command, capture_output=True, text=True, timeout=120, check=True).stdout)


def test_image_headers_give_the_size_without_decoding():
    image = np.zeros((37, 53, 3), np.uint8)
    for extension, params in ((".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]), (".bmp", [])):
        data = cv2.imencode(extension, image, params)[1].tobytes()
        assert declared_size_wh(io.BytesIO(data)) == (53, 37)
    huge = PNG_MAGIC + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 100_000, 100_000) + bytes(5)
    assert declared_size_wh(io.BytesIO(huge)) == (100_000, 100_000)  # 37 bytes declaring 10 gigapixels
    jpeg = cv2.imencode(".jpg", image)[1].tobytes()
    for bad in (b"GIF89a" + bytes(20), jpeg[:30], PNG_MAGIC + bytes(16), b"\xff\xd8" + b"\xff" * 100):
        with pytest.raises(InvalidImageError):
            declared_size_wh(io.BytesIO(bad))


def test_four_huge_one_colour_photographs_are_refused_in_seconds(tmp_path):
    folder = one_colour_pngs(tmp_path / "huge", 4, 6300, 6300)
    started = time.monotonic()
    with pytest.raises(CalibrationError, match=r"view00.png: 6300x6300 px \(39.7 MP\).*max_image_megapixels"):
        read_board_images(folder)  # from the header, before anything is decoded
    # With the limit raised to any image's, each is decoded in turn and searched shrunk: no board, in seconds.
    with pytest.raises(CalibrationError, match="found in 0 of 4 views"):
        calibrate(read_board_images(folder, CameraCalibrationSettings(max_image_megapixels=40)), BOARD)
    assert time.monotonic() - started < 60
    (folder / "view01.png").write_bytes(PNG_MAGIC + struct.pack(">I", 13) + b"IHDR" + struct.pack(">II", 9**5, 9**5))
    with pytest.raises(CalibrationError, match="view01.png: 59049x59049 px"):
        read_board_images(folder, CameraCalibrationSettings(max_image_megapixels=40))


def test_a_run_over_its_pixel_budget_is_refused_naming_the_image_and_the_budget(tmp_path):
    folder = one_colour_pngs(tmp_path / "many", 3, 1000, 1000)
    limits = CameraCalibrationSettings(max_total_megapixels=2.5)
    with pytest.raises(CalibrationError, match=r"view02.png: .* 3.0 MP, over the 2.5 MP .*max_total_megapixels"):
        read_board_images(folder, limits)
    assert len(list(read_board_images(folder, limits.model_copy(update={"max_total_megapixels": 3.0})))) == 3


def test_many_of_the_largest_photographs_take_the_memory_of_one(tmp_path):
    one = peak_memory_of_calibrating(one_colour_pngs(tmp_path / "one", 1, 6000, 4000))  # 24 MP: the largest
    six = peak_memory_of_calibrating(one_colour_pngs(tmp_path / "six", 6, 6000, 4000))
    assert one["rc"] == six["rc"] == 2 and "found in 0 of 6 views" in six["stderr"], six["stderr"]
    # Kept, each grey image would add 24 MB (an RGB one 72 MB): the peak is one image's, whatever the count.
    assert six["peak_mb"] - one["peak_mb"] < 40, (one, six)
    assert six["peak_mb"] < 1024, six


def test_a_large_photograph_is_searched_shrunk_and_its_corners_refined_at_full_size():
    truth = PinholeCamera(640, 480, 560.0, 556.0, 327.0, 231.0, (-0.1, 0.03, 0.0, 0.0, 0.0))
    views = synthetic_views(truth)
    report = calibrate(views, BOARD, search_max_megapixels=0.1)  # searched at 365x274, refined at 640x480
    c = report.camera
    assert c.fx_px == pytest.approx(truth.fx_px, rel=0.015) and c.fy_px == pytest.approx(truth.fy_px, rel=0.015)
    assert abs(c.cx_px - truth.cx_px) < 2 and abs(c.cy_px - truth.cy_px) < 2 and len(report.views_used) == 12
    for view in views[:2]:  # 3x enlarged (2.8 MP): searched at 1 MP, the corners land on the original's
        large = find_board(cv2.resize(view, (1920, 1440), interpolation=cv2.INTER_CUBIC), BOARD)
        offsets = (large + 0.5) / 3 - 0.5 - find_board(view, BOARD)
        assert np.abs(offsets).mean() < 0.25 and np.abs(offsets.reshape(-1, 2).mean(axis=0)).max() < 0.1


def test_the_settings_point_at_the_camera_file_and_load(tmp_path):
    config = tmp_path / "pepper-grasp.toml"
    config.write_text("[grasp]\nhand = 'left'\n")
    settings = write_camera_file_setting(config, tmp_path / "cameras.json")
    assert settings.robot.camera_file == str((tmp_path / "cameras.json").resolve())
    assert load_settings(config).grasp.hand == "left"  # the rest kept


# -- the simulated robot's cameras ----------------------------------------------------------------------


def test_each_simulated_robot_has_its_own_off_nominal_cameras():
    spec = load_scenario()
    first, second = generate_world(spec, 0).cameras["top"], generate_world(spec, 1).cameras["top"]
    assert first != second and not first.nominal
    assert generate_world(spec, 0).cameras == generate_world(spec, 0).cameras  # seeded
    assert 0.93 <= first.focal_scale <= 1.07


def test_the_lens_puts_each_point_where_the_distorted_camera_projects_it():
    true = true_intrinsics(NOMINAL_VGA, TrueCamera(1.05, 1.0, (6.0, -8.0), (-0.14, 0.05, 0.001, -0.001, 0.0)))
    point = np.array([0.21, -0.13, 0.8])
    lens = lens_map(true)
    u, v = true.project(point)
    sampled = np.array([lens.map_x[round(v), round(u)], lens.map_y[round(v), round(u)]])
    # The distorted pixel samples the canvas where the pinhole sees the same point (to the pixel's rounding).
    assert np.linalg.norm(sampled - lens.canvas.project(point)) < 1.5

    def flat(camera):
        rgb = np.zeros((camera.height_px, camera.width_px, 3), np.uint8)
        return rgb, np.full((camera.height_px, camera.width_px), 7, np.int32)

    image, labels = through_lens(true, flat)
    assert image.shape == (480, 640, 3) and (labels == 7).all()


@pytest.mark.slow
def test_calibrating_the_simulated_robot_recovers_its_true_camera(tmp_path):
    out = tmp_path / "cameras.json"
    result = subprocess.run(
        [sys.executable, "-m", "backend.cli", "calibrate", "camera", "--robot", "sim", "--trial", "3"]
        + ["--camera", "top", "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    figures = json.loads(result.stdout)
    truth = figures["simulated_truth"]
    assert figures["fx_px"] == pytest.approx(truth["fx_px"], rel=0.01)
    assert figures["fy_px"] == pytest.approx(truth["fy_px"], rel=0.01)
    assert abs(figures["cx_px"] - truth["cx_px"]) < 2 and abs(figures["cy_px"] - truth["cy_px"]) < 2
    assert figures["rms_px"] < 0.5
    assert load_camera_file(out)["top"].camera.fx_px == pytest.approx(figures["fx_px"], abs=1e-3)
