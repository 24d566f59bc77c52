"""`pepper-grasp calibrate timing` measures how late a robot's images are: the head sweeps, and the delay that
aligns the images' own turns with the joint readings' is the image delay. The adapter then dates captures
by it. Against the virtual Pepper, whose images come N ms (`--image-delay-ms`) plus their bytes' time over
the link after their capture, it finds N + that time within 5 ms, on delays the method was not tuned on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.config import NaoqiSettings, Settings
from backend.errors import CalibrationError
from backend.geometry.camera import PinholeCamera
from backend.geometry.camera_file import (
    CameraCalibration,
    ImageDelay,
    load_camera_file,
    load_image_delays,
    save_camera_calibration,
    save_image_delay,
)
from robot_adapters.naoqi.timing_calibration import TimingRecord, fit_image_delay

QVGA_YUV422_BYTES = 320 * 240 * 2


def synthetic_sweep(
    delay_s: float, clock_offset_s: float = 50.0, seed: int = 0, sensor_cycle_s: float = 0.01, read_s: float = 0.003
) -> TimingRecord:
    """A head swinging as a sine, seen at 15 fps by a camera whose images arrive `delay_s` (plus up to 20 ms of
    polling) after their capture, on a robot clock `clock_offset_s` behind ours; shifts with 0.2 px noise. Its
    HeadYaw sensor is sampled every `sensor_cycle_s` and held (as NAOqi's DCM writes ALMemory), read every
    `read_s` or so."""
    rng = np.random.default_rng(seed)
    fx = 280.0
    yaw = lambda t: 0.35 * np.sin(2 * np.pi * t / 1.5)  # noqa: E731
    captures = np.arange(0.0, 4.5, 1 / 15)
    arrivals = captures + delay_s + rng.uniform(0.0, 0.02, len(captures))
    arrivals[5] = captures[5] + delay_s  # one image came as fast as images come
    shifts = fx * np.tan(np.diff(yaw(captures), prepend=np.nan)) + rng.normal(0, 0.2, len(captures))
    joint_times = np.cumsum(rng.uniform(0.5, 1.5, int(5.5 / read_s)) * read_s) - 0.5
    phase = rng.uniform(0, sensor_cycle_s)
    sampled = np.floor((joint_times - phase) / sensor_cycle_s) * sensor_cycle_s + phase  # the last sample's time
    return TimingRecord(captures - clock_offset_s, arrivals, shifts, joint_times, yaw(sampled), fx)


@pytest.mark.parametrize("delay_s", [0.035, 0.11, 0.25])
def test_the_fit_recovers_the_delay_from_a_sweep_whatever_the_robot_clock(delay_s):
    fit = fit_image_delay(synthetic_sweep(delay_s), max_delay_s=0.5, min_pairs=20)
    assert fit.delay_s == pytest.approx(delay_s, abs=0.002)
    assert fit.correlation > 0.99 and fit.scale == pytest.approx(1.0, abs=0.02)


# Our reads come well under a cycle apart.
@pytest.mark.parametrize("sensor_cycle_s, read_s", [(0.01, 0.003), (0.02, 0.004), (0.012, 0.004)])
def test_a_sensor_sampled_and_held_does_not_bias_the_delay_whatever_its_cycle_and_our_reads(sensor_cycle_s, read_s):
    # Dated when read, a held value is on average half a cycle old: the delay would come out that much short.
    fit = fit_image_delay(synthetic_sweep(0.1, sensor_cycle_s=sensor_cycle_s, read_s=read_s), 0.5, 20)
    assert fit.delay_s == pytest.approx(0.1, abs=0.002)
    assert fit.sensor_cycle_ms == pytest.approx(sensor_cycle_s * 1e3, rel=0.1)


def test_a_sweep_without_usable_image_shifts_is_refused_with_the_likely_cause():
    record = synthetic_sweep(0.1)
    blank = TimingRecord(
        record.stamps_s,
        record.arrivals_s,
        np.full_like(record.shifts_px, np.nan),
        record.joint_times_s,
        record.joint_yaw_rad,
        record.fx_px,
    )
    with pytest.raises(CalibrationError, match="textured scene"):
        fit_image_delay(blank, max_delay_s=0.5, min_pairs=20)


# -- the camera file ----------------------------------------------------------------------------------------


def test_the_delay_is_kept_in_the_camera_file_beside_the_cameras(tmp_path):
    file = tmp_path / "pepper.json"
    camera = CameraCalibration(PinholeCamera(640, 480, 560.0, 556.0, 321.0, 243.0), 0.2, 20, 1.7e9)
    save_camera_calibration(file, "robot", "top", camera)
    save_image_delay(file, "robot", ImageDelay("qvga", "yuv422", 0.0731, 0.004, 60, 1.8e9))
    save_camera_calibration(file, "robot", "bottom", camera)  # a later camera calibration keeps the delay
    assert set(load_camera_file(file)) == {"top", "bottom"}
    assert load_image_delays(file)["qvga/yuv422"].delay_s == 0.0731


def test_a_camera_file_from_before_image_delays_still_loads(tmp_path):
    file = tmp_path / "old.json"
    entry = {"width_px": 640, "height_px": 480, "fx_px": 556.1, "fy_px": 553.0, "cx_px": 322.4, "cy_px": 246.2}
    entry |= {"distortion": [0, 0, 0, 0, 0], "rms_px": 0.2, "views": 14, "calibrated_wall_s": 1.7e9}
    file.write_text(json.dumps({"format": 1, "robot": "sim", "cameras": {"top": entry}}))
    assert load_image_delays(file) == {} and set(load_camera_file(file)) == {"top"}


@pytest.mark.parametrize(
    "delays",
    [
        {"qvga/yuv422": {"delay_s": 2.0, "fit_rms_rad": 0.0, "frames": 1, "measured_wall_s": 0.0}},
        {"qvga/yuv422": {"delay_s": math.nan, "fit_rms_rad": 0.0, "frames": 1, "measured_wall_s": 0.0}},
        {"qvga/hsv": {"delay_s": 0.1, "fit_rms_rad": 0.0, "frames": 1, "measured_wall_s": 0.0}},
        {"qvga/rgb": {"delay_s": "soon"}},
        ["not", "an", "object"],
    ],
)
def test_a_malformed_image_delay_is_refused(tmp_path, delays):
    file = tmp_path / "bad.json"
    file.write_text(json.dumps({"format": 1, "robot": "r", "cameras": {}, "image_delays": delays}))
    with pytest.raises(CalibrationError):
        load_image_delays(file)


def test_the_adapter_dates_frames_by_the_measured_delay_and_by_the_setting_without_one():
    pytest.importorskip("qi")
    from robot_adapters.naoqi.camera import CameraStream
    from robot_adapters.naoqi.connection import NaoqiLink

    settings = NaoqiSettings(camera_latency_s=0.06)
    link = NaoqiLink("tcp://127.0.0.1:1", None, settings, answered=lambda: None, has_fallen=lambda: False)
    measured = {"qvga/yuv422": ImageDelay("qvga", "yuv422", 0.0731, 0.004, 60, 1.8e9)}
    stream = CameraStream(link, settings, {}, measured)
    assert stream.image_delay_s("qvga") == 0.0731
    assert stream.image_delay_s("vga") == 0.06  # not measured at VGA
    assert stream.clock.delay_s == 0.0731
    rgb = CameraStream(link, settings.model_copy(update={"camera_color_space": "rgb"}), {}, measured)
    assert rgb.image_delay_s("qvga") == 0.06  # measured for kYUV422 images only


# -- against the virtual Pepper -----------------------------------------------------------------------------


def calibrate(url: str, *extra: str) -> tuple[int, str, str]:
    import contextlib
    import io

    from backend.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["calibrate", "timing", "--robot", url, *extra])
    return code, out.getvalue(), err.getvalue()


@pytest.mark.slow
# Held out: the sweep and the fit were tuned on 60 and 90 ms (40 and 130 were looked at while fixing it). Above
# the virtual Pepper's own floor: an image cannot come sooner than it takes to draw (27-42 ms, longer on a busy
# machine), so a smaller N is not what it serves.
@pytest.mark.parametrize("delay_ms", [100, 150])
def test_calibrate_timing_finds_the_virtual_peppers_image_delay_within_5_ms(tmp_path, delay_ms):
    pytest.importorskip("qi")
    from robot_adapters.virtual_naoqi.process import running_virtual_pepper, tell

    link_mbps = Settings().sim.image_link_mbit_s
    nominal_s = delay_ms / 1000 + QVGA_YUV422_BYTES * 8 / (link_mbps * 1e6)  # N, then the bytes over the link
    file = tmp_path / "pepper.json"
    with running_virtual_pepper(extra=["--image-delay-ms", str(delay_ms)], judged=True) as (process, url):
        code, out, err = calibrate(url, "--json", "--write", "--out", str(file))
        # The truth is what the robot delivered: N and the link, and on a busy machine the time an image takes
        # to draw beyond N, which a real robot under load has too.
        truth_s = tell(process, "images")["youngest_answer_s"]["qvga/yuv422"]
    assert code == 0, err
    figures = json.loads(out)
    assert nominal_s - 0.002 <= truth_s <= nominal_s + 0.03, truth_s
    assert figures["delay_s"] == pytest.approx(truth_s, abs=0.005), (figures, truth_s)
    assert figures["correlation"] > 0.95 and figures["color_space"] == "yuv422"
    assert load_image_delays(file)["qvga/yuv422"].delay_s == figures["delay_s"]


@pytest.mark.slow
def test_a_resting_robot_is_not_woken_the_command_says_so_and_stops():
    qi = pytest.importorskip("qi")
    from robot_adapters.virtual_naoqi.process import running_virtual_pepper

    with running_virtual_pepper() as (_, url):
        session = qi.Session()
        session.connect(url)
        motion = session.service("ALMotion")
        motion.rest()
        code, _, err = calibrate(url)
        assert code == 2 and "resting" in err and "nothing was moved" in err
        assert not motion.robotIsWakeUp()
        session.close()
