"""`pepper-grasp calibrate depth`: a per-camera scale and offset from images with tape-measured distances."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import tomllib

import numpy as np
import pytest

from backend.cli import main
from backend.config import PerceptionSettings, Settings, SimSettings, load_settings
from backend.errors import CalibrationError
from backend.perception.calibration import CalibrationFit, calibrate, fit_scale_offset, load_samples, write_calibration
from backend.perception.depth import TARGET_HEIGHT_FRACTION
from backend.perception.oracles import SegmentationDetector
from backend.util.images import write_png
from robot_adapters.sim.scenario import generate_world
from robot_adapters.sim.session import SimSession
from tests.support.grasp_sim import DATASHEET_SCENARIO

TRUE_FACTOR = 1.25  # the tape reads this much more than the truth: a miscalibration to recover


def _image(path, width=320, height=240):
    write_png(path, np.full((height, width, 3), 128, dtype=np.uint8))


def _dataset(folder, rows, header=("image", "camera", "distance_m", "x_min", "y_min", "x_max", "y_max")):
    folder.mkdir(exist_ok=True)
    with open(folder / "samples.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    for row in rows:
        if row and not (folder / row[0]).exists() and str(row[0]).endswith(".png"):
            _image(folder / row[0])
    return folder


# -------------------------------------------------------------------- fit --


def test_the_fit_recovers_a_known_scale_and_offset_through_noise():
    rng = np.random.default_rng(4)
    estimated = rng.uniform(0.3, 2.0, 40)
    measured = 1.18 * estimated - 0.04 + rng.normal(0.0, 0.005, estimated.size)
    scale, offset = fit_scale_offset(estimated, measured)
    assert scale == pytest.approx(1.18, abs=0.01)
    assert offset == pytest.approx(-0.04, abs=0.01)


def test_without_an_offset_only_the_scale_is_fitted():
    estimated = np.array([0.5, 1.0, 1.5])
    scale, offset = fit_scale_offset(estimated, 0.9 * estimated + 0.1, fit_offset=False)
    assert offset == 0.0
    assert scale == pytest.approx(float(estimated @ (0.9 * estimated + 0.1) / (estimated @ estimated)))


def test_one_distinct_estimate_falls_back_to_the_scale_alone():
    scale, offset = fit_scale_offset([0.8, 0.8], [1.0, 1.02])
    assert offset == 0.0
    assert scale == pytest.approx(1.01 / 0.8)
    assert fit_scale_offset([0.5], [0.6]) == (pytest.approx(1.2), 0.0)


@pytest.mark.parametrize(
    ("estimated", "measured", "message"),
    [
        ([], [], "no sample"),
        ([1.0, 2.0], [1.0], "2 estimated distances but 1 measured"),
        ([1.0, math.nan], [1.0, 2.0], "finite"),
        ([1.0, 2.0], [2.0, 1.0], "do not grow with the measured distances"),
    ],
)
def test_a_fit_that_cannot_be_made_says_why(estimated, measured, message):
    with pytest.raises(CalibrationError, match=message):
        fit_scale_offset(estimated, measured)


# ---------------------------------------------------------------- dataset --


def test_a_dataset_loads_with_its_defaults(tmp_path):
    folder = _dataset(
        tmp_path / "set",
        [["a.png", "top", "0.8", "10", "20", "30", "60", "0.1", "0.3", "0.72"], ["b.png", "Bottom", "0.4", *[""] * 6]],
        header=(
            "image",
            "camera",
            "distance_m",
            "x_min",
            "y_min",
            "x_max",
            "y_max",
            "head_yaw_rad",
            "head_pitch_rad",
            "support_height_m",
        ),
    )
    top, bottom = load_samples(folder)
    assert (top.camera, top.distance_m, top.box_xyxy_px) == ("top", 0.8, (10.0, 20.0, 30.0, 60.0))
    assert (top.head_yaw_rad, top.head_pitch_rad, top.support_height_m) == (0.1, 0.3, 0.72)
    assert (bottom.camera, bottom.box_xyxy_px, bottom.head_pitch_rad, bottom.support_height_m) == (
        "bottom",
        None,
        0.0,
        None,
    )


def test_a_missing_folder_or_csv_is_an_error(tmp_path):
    with pytest.raises(CalibrationError, match="no calibration dataset folder"):
        load_samples(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CalibrationError, match="has no samples.csv"):
        load_samples(tmp_path / "empty")


@pytest.mark.parametrize(
    ("header", "row", "message"),
    [
        (("image", "camera"), ["a.png", "top"], "lacks the column.*distance_m"),
        (("image", "camera", "distance_m", "head_pitch"), ["a.png", "top", "1", "0"], "unknown column.*head_pitch"),
        (("image", "camera", "distance_m", "x_min"), ["a.png", "top", "1", "3"], "all of the box columns"),
        (("image", "camera", "distance_m"), ["a.png", "top", "nan"], "line 2: distance_m must be a finite number"),
        (("image", "camera", "distance_m"), ["a.png", "top", "-0.5"], "distance_m must be a positive distance"),
        (("image", "camera", "distance_m"), ["a.png", "top", "one"], "distance_m must be a number, got 'one'"),
        (("image", "camera", "distance_m"), ["a.png", "side", "1"], "camera must be 'top' or 'bottom', got 'side'"),
        (("image", "camera", "distance_m"), ["gone.jpg", "top", "1"], "no image file .*gone.jpg"),
        (
            ("image", "camera", "distance_m", "x_min", "y_min", "x_max", "y_max"),
            ["a.png", "top", "1", "30", "10", "20", "40"],
            "x_min < x_max",
        ),
        (
            ("image", "camera", "distance_m", "x_min", "y_min", "x_max", "y_max"),
            ["a.png", "top", "1", "30", "", "20", "40"],
            "all of x_min, y_min, x_max, y_max or none",
        ),
    ],
)
def test_bad_samples_are_errors_that_name_the_problem(tmp_path, header, row, message):
    folder = _dataset(tmp_path / "set", [row], header=header)
    with pytest.raises(CalibrationError, match=message):
        load_samples(folder)


def test_a_csv_without_rows_is_an_error(tmp_path):
    folder = _dataset(tmp_path / "set", [])
    with pytest.raises(CalibrationError, match="holds no samples"):
        load_samples(folder)


def test_an_image_that_does_not_decode_is_skipped_with_its_reason(tmp_path):
    folder = tmp_path / "set"
    folder.mkdir()
    (folder / "broken.png").write_bytes(b"not a png")
    _dataset(folder, [["broken.png", "top", "1.0", "10", "10", "20", "40"]])
    with pytest.raises(CalibrationError, match="no usable sample for the top camera.*broken.png: the image does not"):
        calibrate(folder, Settings(), cameras=("top",))


def test_a_camera_missing_from_the_dataset_is_an_error_only_when_it_is_the_only_one_asked(tmp_path):
    folder = _dataset(tmp_path / "set", [["a.png", "top", "1.0", "10", "10", "20", "40"]])
    with pytest.raises(CalibrationError, match="no sample for the bottom camera"):
        calibrate(folder, Settings(), cameras=("bottom",))


def test_a_two_view_camera_cannot_be_calibrated_from_single_images(tmp_path):
    folder = _dataset(tmp_path / "set", [["a.png", "bottom", "0.4", "10", "10", "20", "40"]])
    settings = Settings(perception=PerceptionSettings(depth_bottom="two-view"))
    with pytest.raises(CalibrationError, match="bottom camera's depth is two-view, which needs two looks"):
        calibrate(folder, settings)


def test_samples_without_a_box_need_a_detector_that_can_run(tmp_path):
    folder = _dataset(tmp_path / "set", [["a.png", "top", "1.0", "", "", "", ""]])
    settings = Settings(perception=PerceptionSettings(detector="sim-oracle"))
    with pytest.raises(CalibrationError, match="samples without a box need the configured detector"):
        calibrate(folder, settings)


def test_samples_without_a_box_take_the_detectors_confirmed_box_or_are_skipped(tmp_path, monkeypatch):
    import backend.perception.factory as factory
    from backend.perception.detection import Detection
    from backend.perception.look import LookResult

    box = Detection("bottle", 0.9, (150.0, 100.0, 170.0, 150.0))

    class Look:  # confirms a bottle in bright images only
        def look(self, image):
            confirmed = (box,) if image.mean() > 100 else ()
            return LookResult(confirmed, confirmed, confirmed)

    monkeypatch.setattr(factory, "build_look", lambda settings, truth=None: Look())
    folder = tmp_path / "set"
    folder.mkdir()
    write_png(folder / "dark.png", np.zeros((240, 320, 3), dtype=np.uint8))
    rows = [
        ["bright.png", "top", "1.0", "", "", "", "", "0", "0.2"],
        ["dark.png", "top", "1.0", "", "", "", "", "0", "0.2"],
    ]
    _dataset(
        folder,
        rows,
        header=("image", "camera", "distance_m", "x_min", "y_min", "x_max", "y_max", "head_yaw_rad", "head_pitch_rad"),
    )
    settings = Settings(perception=PerceptionSettings(depth_top="support-plane", support_height_m=0.7))
    (fit,) = calibrate(folder, settings)
    assert fit.samples_used == 1
    assert fit.skipped == [("dark.png", "no box given and the detector confirms no bottle")]


# ------------------------------------------------------------------ write --


def _fit(camera, scale, offset):
    return CalibrationFit(camera, scale, offset, 5, 0.3, 0.01)


def test_writing_keeps_other_sections_and_comments_and_loads_as_settings(tmp_path):
    config = tmp_path / "pepper-grasp.toml"
    config.write_text(
        "# my robot\n"
        "[ik]\n"
        "max_iterations = 42  # tuned on the arm\n\n"
        "[perception]\n"
        'depth_top = "support-plane"\n\n'
        "[perception.depth_calibration_bottom]\n"
        "# measured last week\n"
        "scale = 1.1\n"
    )
    settings = write_calibration(config, [_fit("top", 1.2345678, -0.0123), _fit("bottom", 0.95, 0.02)])
    text = config.read_text()
    assert "# my robot" in text and "# tuned on the arm" in text and "# measured last week" in text
    assert settings == load_settings(config)
    assert settings.ik.max_iterations == 42
    assert settings.perception.depth_top == "support-plane"
    assert settings.perception.depth_calibration_top.scale == pytest.approx(1.234568)
    assert settings.perception.depth_calibration_top.offset_m == pytest.approx(-0.0123)
    assert settings.perception.depth_calibration_bottom.scale == pytest.approx(0.95)
    assert settings.perception.depth_calibration_bottom.offset_m == pytest.approx(0.02)


def test_writing_creates_a_missing_file_with_only_the_calibration(tmp_path):
    config = tmp_path / "sub" / "new.toml"
    write_calibration(config, [_fit("bottom", 1.05, 0.0)])
    data = tomllib.loads(config.read_text())
    assert data == {"perception": {"depth_calibration_bottom": {"scale": 1.05, "offset_m": 0.0}}}
    assert load_settings(config).perception.depth_calibration_top.scale == 1.0


def test_a_fit_the_settings_cannot_take_is_not_written(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[ik]\nmax_iterations = 7\n")
    with pytest.raises(CalibrationError, match="offset within 1 m"):
        write_calibration(config, [_fit("top", 1.0, 3.0)])
    assert config.read_text() == "[ik]\nmax_iterations = 7\n"


def test_a_file_that_is_not_toml_is_left_alone(tmp_path):
    config = tmp_path / "c.toml"
    config.write_text("[ik\n")
    with pytest.raises(CalibrationError, match="not valid TOML"):
        write_calibration(config, [_fit("top", 1.1, 0.0)])
    assert config.read_text() == "[ik\n"


# ------------------------------------------------ end to end, simulated --


CAMERA_PITCH_RAD = {"top": 0.0, "bottom": 0.698132}  # optical axis below the head's
SIM_LOOKS = [("top", 0.6), ("top", 1.1), ("top", 1.7), ("bottom", 0.4), ("bottom", 0.6), ("bottom", 0.85)]


def _sim_look(trial: int, camera: str, distance_m: float, lateral_m: float, asset_dir):
    """A frame of the bottle from about `distance_m` away, head aimed at it; its box and true distance."""
    world = generate_world(DATASHEET_SCENARIO, trial)
    camera_height = 1.15 if camera == "top" else 1.05
    drop = camera_height - (world.table.height_m + world.target.height_m / 2)
    horizontal = math.sqrt(max(distance_m**2 - drop**2, 0.0)) + 0.05  # the cameras sit ~5 cm ahead of the base
    facing = world.table.yaw_rad + math.pi
    bx, by, _ = world.target.position_m
    x = bx - horizontal * math.cos(facing) - lateral_m * math.sin(facing)
    y = by - horizontal * math.sin(facing) + lateral_m * math.cos(facing)
    world = dataclasses.replace(world, robot_start=(x, y, facing))
    with SimSession(world, SimSettings(realtime_factor=0.0), asset_dir) as sim:
        adapter, truth = sim.adapter, sim.truth
        adapter.connect()
        bottle = truth.target_in_base()
        adapter.move_to(0.0, 0.0, math.atan2(bottle[1], bottle[0]))
        target = truth.target_point_in_base(TARGET_HEIGHT_FRACTION)
        neck_m = 0.820 + 0.1699 + 0.11
        pitch = math.atan2(neck_m - target[2], math.hypot(target[0], target[1])) - CAMERA_PITCH_RAD[camera]
        adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [math.atan2(target[1], target[0]), pitch], 0.4)
        adapter.select_camera(camera)
        frame = adapter.camera_frame()
        boxes = SegmentationDetector(truth).detect(frame.image_rgb)
        assert boxes, f"the bottle is not in view of the {camera} camera"
        point = truth.target_point_in_base(TARGET_HEIGHT_FRACTION)
        return frame, boxes[0], float(np.linalg.norm(point - frame.T_base_camera[:3, 3])), world.table.height_m


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory):
    """Six simulated looks at the bottle, labelled with the true distance times TRUE_FACTOR.

    The bottom camera's looks reach 0.85 m, so that its three distances tell a scale from an offset.
    """
    folder = tmp_path_factory.mktemp("calibration")
    assets = tmp_path_factory.mktemp("assets")
    rows = []
    for trial, (camera, distance) in enumerate(SIM_LOOKS):
        frame, box, true_distance, table_height = _sim_look(trial, camera, distance, 0.05 * (trial % 3 - 1), assets)
        name = f"{trial:02d}_{camera}.png"
        write_png(folder / name, frame.image_rgb)
        rows.append(
            [
                name,
                camera,
                f"{true_distance * TRUE_FACTOR:.4f}",
                *(f"{v:.2f}" for v in box.box_xyxy_px),
                f"{frame.joints_rad['HeadYaw']:.5f}",
                f"{frame.joints_rad['HeadPitch']:.5f}",
                f"{table_height:.4f}",
            ]
        )
    header = ("image", "camera", "distance_m", "x_min", "y_min", "x_max", "y_max")
    header += ("head_yaw_rad", "head_pitch_rad", "support_height_m")
    return _dataset(folder, rows, header=header)


def test_a_simulated_dataset_gives_back_the_known_scale(sim_dataset):
    settings = Settings(perception=PerceptionSettings(depth_top="support-plane", depth_bottom="support-plane"))
    fits = {fit.camera: fit for fit in calibrate(sim_dataset, settings)}
    assert set(fits) == {"top", "bottom"}
    assert fits["top"].samples_used == 3 and fits["bottom"].samples_used == 3
    for fit in fits.values():
        assert fit.skipped == []
        assert fit.estimator == "support-plane"
        assert fit.scale == pytest.approx(TRUE_FACTOR, abs=0.03), fit
        assert fit.rmse_after_m < 0.2 * fit.rmse_before_m, fit
        assert fit.rmse_after_m < 0.02


def test_the_cli_writes_the_fit_into_the_settings_file(sim_dataset, tmp_path, capsys):
    config = tmp_path / "pepper-grasp.toml"
    config.write_text('# bench robot\n[perception]\ndepth_top = "support-plane"\ndepth_bottom = "support-plane"\n')
    assert main(["calibrate", "depth", str(sim_dataset), "--write", "--config", str(config), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["written"] == str(config)
    assert set(report["cameras"]) == {"top", "bottom"}
    settings = load_settings(config)
    assert "# bench robot" in config.read_text()
    for camera in ("top", "bottom"):
        written = getattr(settings.perception, f"depth_calibration_{camera}")
        assert written.scale == pytest.approx(report["cameras"][camera]["scale"], abs=1e-5)
        assert written.scale == pytest.approx(TRUE_FACTOR, abs=0.03)


def test_the_cli_prints_a_readable_report_and_fails_cleanly_on_a_bad_dataset(
    sim_dataset, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # no settings file: the defaults (fused depth, a support plane alone here)
    monkeypatch.delenv("PEPPER_GRASP_CONFIG", raising=False)
    assert main(["calibrate", "depth", str(sim_dataset), "--camera", "top", "--no-offset"]) == 0
    out = capsys.readouterr().out
    assert "top camera" in out and "bottom camera" not in out
    assert "offset +0.0000 m" in out and "RMSE" in out and "not written" in out
    assert main(["calibrate", "depth", str(tmp_path / "absent")]) == 2
    assert "no calibration dataset folder" in capsys.readouterr().err
