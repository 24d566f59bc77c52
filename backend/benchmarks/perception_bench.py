"""`pepper-grasp bench perception`: detection and depth by distance band, like the reference's Tables 5.1-5.2.

Scenes are seeded simulated worlds. For each camera and distance band the robot stands facing the
bottle with its head aimed at it, takes a frame, steps sideways for a second view (15 cm per metre
of range, 10-30 cm), and turns away for a frame without the bottle. A "look" is one frame: the
detector's whole-frame pass plus its 2x2 tiles, and each candidate bottle scored again in crops
zoomed to 2x and 3x its size (`backend/perception/look.py`). A bottle counts as found when a
confirmed box contains its true centre; the single-pass figures (frame score only) are reported too.

Depth is scored against the true camera-to-bottle distance (the bottle's axis at mid-height), with
boxes from the embedded detector and from the simulator's segmentation (which isolates the depth
method's own error), and again with realistic pose errors injected: about 1 degree of camera tilt,
1 cm of odometry error between the two views, 1 cm of error in the measured table height.

All scenes are seen by one robot whose cameras are off the datasheet (the scenario's `camera` spread):
each estimator is scored as the software sees the cameras uncalibrated (its plain name) and with them
calibrated from chessboard views first (`/calibrated`, the same images).
"""

from __future__ import annotations

import dataclasses
import math
import platform
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from backend.benchmarks.sim_calibration import calibrate_simulated_robot
from backend.config import Settings
from backend.errors import DepthError
from backend.geometry.camera_file import cameras_of
from backend.geometry.transforms import axis_angle_to_matrix, make_transform
from backend.pepper import HEAD_PITCH_LIMITS_RAD
from backend.perception.depth import TARGET_HEIGHT_FRACTION, FusedDepth, Observation, SupportPlaneDepth, TwoViewDepth
from backend.perception.detection import Detection
from backend.perception.oracles import SegmentationDetector
from backend.perception.support_plane import SupportPlane
from robot_adapters.interface import BasePose, CameraFrame
from robot_adapters.sim.scenario import ScenarioSpec, generate_world
from robot_adapters.sim.session import SimSession

BANDS_M: dict[str, tuple[tuple[float, float], ...]] = {
    "bottom": ((0.30, 0.47),),
    "top": ((0.40, 0.60), (0.60, 1.00), (1.00, 1.50), (1.50, 2.00)),
}
CAMERA_PITCH_RAD = {"top": 0.0, "bottom": 0.698132}  # optical axis below the head's
TILT_ERROR_RAD = math.radians(1.0)
ODOMETRY_ERROR_M = 0.01
TABLE_HEIGHT_ERROR_M = 0.01
EMBEDDED_DEPTH = "embedded"  # each camera's configured method ([perception] depth_top, depth_bottom)
MIN_BOTTLE_PIXELS = 30  # a frame with fewer bottle pixels is not a bottle frame
REFERENCE_RMSE_M = {  # thesis, DAv2-Large at its best max_depth (facts sheet §6)
    ("bottom", "0.30-0.47"): 0.09,
    ("top", "0.40-0.60"): 0.103,
    ("top", "0.60-1.00"): 0.257,
    ("top", "1.00-1.50"): 0.429,
    ("top", "1.50-2.00"): 0.986,
}


def band_name(band: tuple[float, float]) -> str:
    return f"{band[0]:.2f}-{band[1]:.2f}"


def band_of(camera: str, distance_m: float) -> str | None:
    for band in BANDS_M[camera]:
        if band[0] <= distance_m < band[1]:
            return band_name(band)
    return None


@dataclass
class Scene:
    camera: str
    band: str
    distance_m: float
    frame: CameraFrame
    truth_point_base: np.ndarray
    oracle_box: Detection
    second: tuple[CameraFrame, Detection, np.ndarray] | None
    negative: CameraFrame | None
    table_height_m: float


def _aim_head(adapter, truth, camera: str) -> None:
    target = truth.target_point_in_base(TARGET_HEIGHT_FRACTION)
    neck_height = 0.820 + 0.1699
    pitch = math.atan2(neck_height + 0.11 - target[2], math.hypot(target[0], target[1])) - CAMERA_PITCH_RAD[camera]
    pitch = min(max(pitch, HEAD_PITCH_LIMITS_RAD[0]), HEAD_PITCH_LIMITS_RAD[1])
    adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [math.atan2(target[1], target[0]), pitch], 0.4)


def _capture(adapter, truth, camera: str):
    adapter.select_camera(camera)
    frame = adapter.camera_frame()
    boxes = SegmentationDetector(truth, min_pixels=MIN_BOTTLE_PIXELS).detect(frame.image_rgb)
    return frame, (boxes[0] if boxes else None), truth.target_point_in_base(TARGET_HEIGHT_FRACTION)


def side_step_m(distance_m: float, settings: Settings) -> float:
    """How far the robot steps sideways for a second view: wider far out, where a narrow baseline says little."""
    p = settings.perception
    return min(max(p.baseline_per_range * distance_m, p.baseline_min_m), p.baseline_max_m)


def make_scene(
    spec: ScenarioSpec, trial: int, camera: str, band: tuple[float, float], rng, settings, robot_cameras
) -> Scene | None:
    # Every scene is seen by the same robot (its cameras as they really are), in a world of its own.
    world = dataclasses.replace(generate_world(spec, trial % spec.trials), cameras=robot_cameras)
    wanted = float(rng.uniform(*band))
    camera_height = 1.15 if camera == "top" else 1.05
    drop = camera_height - (world.table.height_m + world.target.height_m / 2)
    horizontal = math.sqrt(max(wanted * wanted - drop * drop, 0.0)) + 0.05  # cameras sit ~5 cm ahead of the base
    facing = world.table.yaw_rad + math.pi
    bx, by, _ = world.target.position_m
    lateral = float(rng.uniform(-0.1, 0.1))
    x = bx - horizontal * math.cos(facing) - lateral * math.sin(facing)
    y = by - horizontal * math.sin(facing) + lateral * math.cos(facing)
    world = dataclasses.replace(world, robot_start=(x, y, facing))
    sim_settings = settings.sim.model_copy(update={"realtime_factor": 0.0})
    with SimSession(world, sim_settings) as sim:
        adapter, truth = sim.adapter, sim.truth
        adapter.connect()
        target = truth.target_in_base()
        adapter.move_to(0.0, 0.0, math.atan2(target[1], target[0]))
        _aim_head(adapter, truth, camera)
        frame, box, point = _capture(adapter, truth, camera)
        if box is None:
            return None
        distance = float(np.linalg.norm(point - frame.T_base_camera[:3, 3]))
        band_label = band_of(camera, distance)
        if band_label is None:
            return None
        adapter.move_to(0.0, side_step_m(distance, settings), 0.0)
        second_frame, second_box, second_point = _capture(adapter, truth, camera)
        second = (second_frame, second_box, second_point) if second_box is not None else None
        adapter.move_to(0.0, 0.0, math.pi / 2 * (1 if rng.uniform() < 0.5 else -1))
        adapter.interpolate_angles(["HeadYaw"], [0.0], 0.3)
        negative, negative_box, _ = _capture(adapter, truth, camera)
        if negative_box is not None:  # the bottle is still in view: not a negative
            negative = None
        return Scene(camera, band_label, distance, frame, point, box, second, negative, world.table.height_m)


@dataclass
class DetectionLook:
    key: tuple[str, str]  # camera, band
    distance_m: float
    bottle_px: tuple[float, float]
    bottle_boxes: list[Detection]  # "Bottle" boxes in the frame with the bottle
    negative_boxes: list[Detection] | None  # "Bottle" boxes in the frame without it (None: no such frame)


def detection_figures(looks: list[DetectionLook], threshold: float) -> dict:
    """Precision, recall and accuracy (bottle vs not-bottle frames) overall, up to 1 m, and per band."""

    def tally(selected: list[DetectionLook]) -> dict:
        tp = fn = fp = tn = frames = 0
        for look in selected:
            boxes = [d for d in look.bottle_boxes if d.score >= threshold]
            hit = any(d.contains(look.bottle_px) for d in boxes)
            tp, fn, fp, frames = (
                tp + hit,
                fn + (not hit),
                fp + sum(not d.contains(look.bottle_px) for d in boxes),
                frames + 1,
            )
            if look.negative_boxes is not None:
                wrong = [d for d in look.negative_boxes if d.score >= threshold]
                fp, tn, frames = fp + len(wrong), tn + (not wrong), frames + 1
        return {
            "precision": round(tp / (tp + fp), 4) if tp + fp else None,
            "recall": round(tp / (tp + fn), 4) if tp + fn else None,
            "accuracy": round((tp + tn) / frames, 4) if frames else None,
            "frames": frames,
        }

    by_band: dict[str, dict[str, dict]] = defaultdict(dict)
    for key in sorted({look.key for look in looks}):
        by_band[key[0]][key[1]] = tally([look for look in looks if look.key == key])
    overall = tally(looks)
    return {
        **overall,
        "up_to_1m": tally([look for look in looks if look.distance_m < 1.0]),
        "recall_by_band": {c: {b: f["recall"] for b, f in bands.items()} for c, bands in by_band.items()},
        "precision_by_band": {c: {b: f["precision"] for b, f in bands.items()} for c, bands in by_band.items()},
    }


def _with_tilt(frame: CameraFrame, rng) -> CameraFrame:
    """The frame as a robot with a miscalibrated head would report it: the pose tilted about its x axis."""
    tilt = make_transform(axis_angle_to_matrix((1.0, 0.0, 0.0), float(rng.normal(0.0, TILT_ERROR_RAD))))
    return dataclasses.replace(frame, T_base_camera=frame.T_base_camera @ tilt)


def _with_odometry_error(frame: CameraFrame, rng) -> CameraFrame:
    p = frame.base_odometry
    dx, dy = rng.normal(0.0, ODOMETRY_ERROR_M / math.sqrt(2), 2)
    return dataclasses.replace(frame, base_odometry=BasePose(p.x_m + dx, p.y_m + dy, p.theta_rad))


def run_perception_bench(
    spec: ScenarioSpec,
    settings: Settings | None = None,
    scenes_per_band: int = 12,
    quiet: bool = False,
    plot: Path | None = None,
) -> dict:
    from backend.perception.factory import build_look

    settings = settings or Settings()
    perception = settings.perception
    rng = np.random.default_rng(spec.seed)
    looker = build_look(perception)
    # The robot: the scenario's first, its cameras off the datasheet; calibrated once, as an operator would.
    robot_cameras = generate_world(spec, 0).cameras
    with tempfile.TemporaryDirectory(prefix="pepper-grasp-cameras-") as folder:
        camera_file, fits = calibrate_simulated_robot(spec, 0, settings, Path(folder) / "cameras.json")
        calibration = cameras_of(camera_file)

    def calibrated(frame: CameraFrame) -> CameraFrame:
        k = frame.intrinsics
        return dataclasses.replace(frame, intrinsics=calibration[frame.camera].scaled_to(k.width_px, k.height_px))

    jobs = [(camera, band, i) for camera, bands in BANDS_M.items() for band in bands for i in range(scenes_per_band)]
    scenes: list[Scene] = []
    for n, (camera, band, _) in enumerate(
        tqdm(jobs, desc="scenes", file=sys.stderr, disable=True if quiet else None, leave=False)
    ):
        scene = make_scene(spec, n, camera, band, rng, settings, robot_cameras)
        if scene is not None:
            scenes.append(scene)

    single_pass: list[DetectionLook] = []
    looks: list[DetectionLook] = []
    look_ms = []
    errors: dict[str, dict[tuple[str, str], list[float]]] = defaultdict(lambda: defaultdict(list))
    estimate_ms: dict[str, list[float]] = defaultdict(list)

    def score_depth(name, key, estimator, frame, box, history, truth_distance: float) -> None:
        t0 = time.perf_counter()
        try:
            estimate = estimator.estimate(frame, box, history)
        except DepthError:
            errors[name][key].append(math.inf)
            return
        estimate_ms[name].append((time.perf_counter() - t0) * 1e3)
        errors[name][key].append(estimate.distance_m - truth_distance)

    def target_box(result, frame, point) -> Detection | None:
        px = frame.image_px(point)
        return next((d for d in result.confirmed if d.contains(px)), None)

    for scene in scenes:
        key = (scene.camera, scene.band)
        t0 = time.perf_counter()
        result = looker.look(scene.frame.image_rgb)
        look_ms.append((time.perf_counter() - t0) * 1e3)
        negative = looker.look(scene.negative.image_rgb) if scene.negative is not None else None
        bottle_px = scene.frame.image_px(scene.truth_point_base)
        frame_boxes = [d for d in result.detections if looker.is_target(d)]
        single_pass.append(
            DetectionLook(
                key,
                scene.distance_m,
                bottle_px,
                frame_boxes,
                None if negative is None else [d for d in negative.detections if looker.is_target(d)],
            )
        )
        looks.append(
            DetectionLook(
                key,
                scene.distance_m,
                bottle_px,
                list(result.candidates),
                None if negative is None else list(negative.candidates),
            )
        )

        detector_box = target_box(result, scene.frame, scene.truth_point_base)
        measured_table = scene.table_height_m + float(rng.normal(0.0, TABLE_HEIGHT_ERROR_M))
        plane = SupportPlaneDepth(scene.table_height_m)
        noisy_plane = SupportPlaneDepth(measured_table)
        tilted_first = _with_tilt(scene.frame, rng)
        for box_source, box in {"oracle-boxes": scene.oracle_box, "detector-boxes": detector_box}.items():
            if box is None:
                continue
            score_depth(f"support-plane/{box_source}", key, plane, scene.frame, box, (), scene.distance_m)
            score_depth(
                f"support-plane/{box_source}/calibrated", key, plane, calibrated(scene.frame), box, (), scene.distance_m
            )
            score_depth(
                f"support-plane/{box_source}/pose-errors", key, noisy_plane, tilted_first, box, (), scene.distance_m
            )
        if scene.second is None:
            continue
        second_frame, second_box, second_point = scene.second
        truth_distance = float(np.linalg.norm(second_point - second_frame.T_base_camera[:3, 3]))
        second_detected = target_box(looker.look(second_frame.image_rgb), second_frame, second_point)
        noisy_first_frame = _with_odometry_error(tilted_first, rng)
        tilted_second = _with_tilt(second_frame, rng)
        pairs = {"oracle-boxes": (scene.oracle_box, second_box)}
        if detector_box is not None and second_detected is not None:
            pairs["detector-boxes"] = (detector_box, second_detected)
        for box_source, (first_box, box) in pairs.items():
            exact = [Observation(scene.frame, first_box)]
            noisy = [Observation(noisy_first_frame, first_box)]
            for method, exact_estimator, noisy_estimator in (
                ("two-view", TwoViewDepth(), TwoViewDepth()),
                ("fused", _fused(perception, scene.table_height_m), _fused(perception, measured_table)),
            ):
                score_depth(f"{method}/{box_source}", key, exact_estimator, second_frame, box, exact, truth_distance)
                score_depth(
                    f"{method}/{box_source}/calibrated",
                    key,
                    exact_estimator,
                    calibrated(second_frame),
                    box,
                    [Observation(calibrated(scene.frame), first_box)],
                    truth_distance,
                )
                score_depth(
                    f"{method}/{box_source}/pose-errors",
                    key,
                    noisy_estimator,
                    tilted_second,
                    box,
                    noisy,
                    truth_distance,
                )

    # The embedded default: each camera's configured method, with the detector's boxes.
    chosen = {"top": perception.depth_top, "bottom": perception.depth_bottom}
    for suffix in ("", "/pose-errors", "/calibrated"):
        name = f"{EMBEDDED_DEPTH}/detector-boxes{suffix}"
        for camera, method in chosen.items():
            source = f"{method}/detector-boxes{suffix}"
            for (cam, band), values in errors.get(source, {}).items():
                if cam == camera:
                    errors[name][(cam, band)] = values
            estimate_ms[name] += estimate_ms.get(source, [])

    def rmse(values: list[float]) -> float | None:
        finite = [v for v in values if math.isfinite(v)]
        return round(math.sqrt(sum(v * v for v in finite) / len(finite)), 4) if finite else None

    detector_name = looker.detector.name
    report = {
        "defaults": {"detector": detector_name, "depth": EMBEDDED_DEPTH, "depth_by_camera": chosen},
        "scenes": len(scenes),
        "look": (
            "one frame: the whole-frame pass plus 2x2 overlapping tiles; each candidate above "
            f"{perception.search_score_min} is scored again in crops zoomed {list(perception.zoom_factors)}x, "
            f"and confirmed when the mean score reaches {perception.confirm_score_min}"
        ),
        "detection": {
            detector_name: {
                **detection_figures(looks, perception.confirm_score_min),
                "score_threshold": perception.confirm_score_min,
                "ms_per_frame": round(float(np.median(look_ms)), 2) if look_ms else None,
                "single_pass": {
                    "score_threshold": perception.search_score_min,
                    **detection_figures(single_pass, perception.search_score_min),
                },
            }
        },
        "cameras": {
            "robot": "the scenario's trial 0 robot, its cameras off the datasheet (the scenario's camera spread)",
            "uncalibrated": "the software assumes the datasheet's cameras (the estimators' plain names)",
            "calibrated": "the same images, with the robot's cameras calibrated from chessboard views (/calibrated)",
            "calibration_rms_px": {camera: round(fit["rms_px"], 4) for camera, fit in fits.items()},
        },
        "depth": {},
        "reference_rmse_m": {
            camera: {band: v for (c, band), v in REFERENCE_RMSE_M.items() if c == camera} for camera in BANDS_M
        },
    }
    for name, per_band in sorted(errors.items()):
        table: dict[str, dict[str, float | None]] = defaultdict(dict)
        failures = 0
        for (camera, band), values in sorted(per_band.items()):
            table[camera][band] = rmse(values)
            failures += sum(not math.isfinite(v) for v in values)
        report["depth"][name] = {
            "rmse_m": dict(table),
            "estimates": sum(len(v) for v in per_band.values()),
            "refused": failures,
            "ms_per_estimate": round(float(np.median(estimate_ms[name])), 3) if estimate_ms[name] else None,
        }
    report["machine"] = f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}"
    if plot is not None:
        plot_rmse(report, plot)
    return report


def _fused(perception, table_height_m: float) -> FusedDepth:
    """The default estimator, given the table's height as the robot measures it from close by."""
    support = SupportPlane(0.0)
    support.measure(table_height_m, TABLE_HEIGHT_ERROR_M)
    return FusedDepth(support, perception.pixel_error_px, perception.tilt_error_rad, perception.odometry_error_m)


def plot_rmse(report: dict, out: Path) -> Path:
    """RMSE against distance band per depth backend, with the reference's figures (like its Fig. 5.4/5.5)."""
    from backend.util.images import blank, draw_dot, draw_line, draw_text, write_png

    bands = [("bottom", band_name(b)) for b in BANDS_M["bottom"]] + [("top", band_name(b)) for b in BANDS_M["top"]]
    series = {"reference (DAv2-L)": [REFERENCE_RMSE_M.get(key) for key in bands]}
    for name, figures in report["depth"].items():
        series[name] = [figures["rmse_m"].get(camera, {}).get(band) for camera, band in bands]
    width, height, margin = 900, 520, 70
    image = blank(width, height)
    top = max([v for values in series.values() for v in values if v is not None] + [0.05])
    scale = math.log10(top * 1.5), math.log10(0.001)

    def y_of(value: float) -> float:
        v = math.log10(max(value, 0.001))
        return margin + (scale[0] - v) / (scale[0] - scale[1]) * (height - 2 * margin)

    x_step = (width - 2 * margin - 220) / (len(bands) - 1)
    black = (0, 0, 0)
    draw_line(image, [(margin, margin), (margin, height - margin), (width - margin - 220, height - margin)], black)
    for tick in (0.001, 0.01, 0.1, 1.0):
        if tick <= top * 1.5:
            draw_text(image, (8, y_of(tick) - 6), f"{tick:g} m", black)
            draw_line(image, [(margin, y_of(tick)), (width - margin - 220, y_of(tick))], (225, 225, 225))
    for i, (camera, band) in enumerate(bands):
        draw_text(image, (margin + i * x_step - 30, height - margin + 8), f"{camera} {band}", black)
    palette = [
        (0, 0, 0),
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
    ]
    for k, (name, values) in enumerate(series.items()):
        colour = palette[k % len(palette)]
        points = [(margin + i * x_step, y_of(v)) for i, v in enumerate(values) if v is not None]
        if len(points) > 1:
            draw_line(image, points, colour, 2)
        for point in points:
            draw_dot(image, point, 3, colour)
        draw_text(image, (width - margin - 200, margin + 16 * k), name, colour)
    draw_text(image, (margin, 20), "depth RMSE by camera and distance band (log scale)", black)
    return write_png(out, image)
