"""Per-camera depth calibration: fit `scale * estimated + offset_m` to tape-measured distances.

A dataset is a folder holding `samples.csv` and the images it names. Columns (header row required):

- `image`: the image file, relative to the folder (PNG, JPEG, BMP or TIFF, decoded by OpenCV as RGB).
- `camera`: `top` or `bottom`.
- `distance_m`: the tape-measured distance from the camera to the object, in metres (positive).
- `x_min,y_min,x_max,y_max` (optional, all four or none): the object's box in pixels, corner-based
  (a whole W x H image is 0,0,W,H). A row with these cells empty, or a file without the columns, uses
  the configured detector's confirmed target box; a sample where it confirms none is skipped.
- `head_yaw_rad,head_pitch_rad` (optional, default 0): the head angles the image was taken at. The
  geometric estimators place the camera from them, the rest of the robot standing (`StandInit`).
- `support_height_m` (optional, default `[perception] support_height_m`): the height above the floor
  of the surface the object stands on.

Example::

    image,camera,distance_m,x_min,y_min,x_max,y_max,head_yaw_rad,head_pitch_rad,support_height_m
    top_060.png,top,0.60,151,88,170,141,0.0,0.35,0.72
    bottom_040.png,bottom,0.40,,,,,0.0,0.10,0.72

Each camera's configured depth estimator runs uncalibrated on its samples, one image each (`fused`
then is its support plane; `two-view` needs two looks and cannot be calibrated from this dataset); a
least-squares line maps its distances onto the measured ones, and `write_calibration` stores it as
`[perception.depth_calibration_top]` / `[perception.depth_calibration_bottom]` in the TOML settings.
A missing folder, file or column, or a cell that is not a valid value, is an error naming the line;
an image that does not decode, has no target box or gives no depth is skipped, with the reason.
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
from collections.abc import Callable, Iterable, MutableMapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pydantic
import tomlkit
import tomlkit.exceptions
from numpy.typing import ArrayLike

from backend.config import DepthCalibration, PerceptionSettings, Settings, load_settings
from backend.errors import CalibrationError, PepperGraspError
from backend.geometry.camera_file import cameras_of
from backend.kinematics.cameras import T_base_camera, default_camera_model
from backend.kinematics.urdf_model import RobotModel, load_urdf
from backend.pepper import CAMERAS, URDF_PATH
from backend.perception.depth import DepthEstimator
from backend.perception.detection import Detection, check_image
from backend.util.images import read_image
from robot_adapters.interface import BasePose, CameraFrame
from robot_adapters.postures import posture

SAMPLES_FILE = "samples.csv"
REQUIRED_COLUMNS = ("image", "camera", "distance_m")
BOX_COLUMNS = ("x_min", "y_min", "x_max", "y_max")
OPTIONAL_COLUMNS = (*BOX_COLUMNS, "head_yaw_rad", "head_pitch_rad", "support_height_m")
STANDING_POSTURE = "StandInit"
# Estimators whose result depends on the support plane: one is built per support height.
PLANE_BACKENDS = ("fused", "support-plane")
MULTI_VIEW_BACKENDS = ("two-view",)  # no estimate from one image
DISTINCT_ESTIMATES_M = 1e-6  # estimates closer than this cannot tell a scale from an offset


@dataclass(frozen=True)
class CalibrationSample:
    image: str  # as written in samples.csv
    path: Path  # the image file
    camera: str  # "top" or "bottom"
    distance_m: float  # tape-measured, camera to object
    box_xyxy_px: tuple[float, float, float, float] | None  # None: the configured detector finds it
    head_yaw_rad: float = 0.0
    head_pitch_rad: float = 0.0
    support_height_m: float | None = None  # None: the configured support height
    line: int = 0  # line in samples.csv, for messages


@dataclass(frozen=True)
class CalibrationFit:
    camera: str
    scale: float
    offset_m: float
    samples_used: int
    rmse_before_m: float
    rmse_after_m: float
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (image, reason)
    estimator: str = ""

    def as_dict(self) -> dict:
        return {
            "camera": self.camera,
            "estimator": self.estimator,
            "scale": self.scale,
            "offset_m": self.offset_m,
            "samples_used": self.samples_used,
            "samples_skipped": len(self.skipped),
            "rmse_before_m": self.rmse_before_m,
            "rmse_after_m": self.rmse_after_m,
            "skipped": [{"image": image, "reason": reason} for image, reason in self.skipped],
        }


# ---------------------------------------------------------------- dataset --


def _number(text: str, column: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CalibrationError(f"{where}: {column} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise CalibrationError(f"{where}: {column} must be a finite number, got {text!r}")
    return value


def _optional(row: dict[str, str], column: str, where: str) -> float | None:
    text = (row.get(column) or "").strip()
    return _number(text, column, where) if text else None


def _parse_row(folder: Path, row: dict[str, str], line: int) -> CalibrationSample:
    where = f"{folder / SAMPLES_FILE} line {line}"
    image = (row.get("image") or "").strip()
    if not image:
        raise CalibrationError(f"{where}: the image cell is empty")
    camera = (row.get("camera") or "").strip().lower()
    if camera not in CAMERAS:
        raise CalibrationError(f"{where}: camera must be 'top' or 'bottom', got {row.get('camera')!r}")
    distance = _number((row.get("distance_m") or "").strip(), "distance_m", where)
    if distance <= 0:
        raise CalibrationError(f"{where}: distance_m must be a positive distance in metres, got {distance}")
    cells = [(row.get(c) or "").strip() for c in BOX_COLUMNS]
    box: tuple[float, float, float, float] | None = None
    if any(cells):
        if not all(cells):
            raise CalibrationError(
                f"{where}: give all of {', '.join(BOX_COLUMNS)} or none (the detector finds the box)"
            )
        x0, y0, x1, y1 = (_number(text, c, where) for text, c in zip(cells, BOX_COLUMNS, strict=True))
        if x1 <= x0 or y1 <= y0 or x0 < 0 or y0 < 0:
            raise CalibrationError(
                f"{where}: the box ({x0}, {y0}, {x1}, {y1}) needs 0 <= x_min < x_max and 0 <= y_min < y_max"
            )
        box = (x0, y0, x1, y1)
    yaw = _optional(row, "head_yaw_rad", where)
    pitch = _optional(row, "head_pitch_rad", where)
    support = _optional(row, "support_height_m", where)
    if support is not None and not 0 <= support <= 2.0:
        raise CalibrationError(f"{where}: support_height_m must lie in [0, 2] m above the floor, got {support}")
    path = folder / image
    if not path.is_file():
        raise CalibrationError(f"{where}: no image file {path}")
    return CalibrationSample(image, path, camera, distance, box, yaw or 0.0, pitch or 0.0, support, line)


def load_samples(folder: str | Path) -> list[CalibrationSample]:
    """The samples of a dataset folder, checked; see the module's docstring for the format."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"no calibration dataset folder {folder}")
    csv_path = folder / SAMPLES_FILE
    if not csv_path.is_file():
        raise CalibrationError(f"the dataset folder {folder} has no {SAMPLES_FILE}")
    try:
        return _read_samples(folder, csv_path)
    except (csv.Error, UnicodeDecodeError) as error:
        raise CalibrationError(f"{csv_path} is not a readable CSV file: {error}") from None


def _read_samples(folder: Path, csv_path: Path) -> list[CalibrationSample]:
    with open(csv_path, newline="", encoding="utf-8-sig") as f:
        reader = csv.DictReader(f)
        header = [name.strip() for name in reader.fieldnames or []]
        reader.fieldnames = header
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise CalibrationError(
                f"{csv_path} lacks the column(s) {', '.join(missing)}; its header is {','.join(header) or '(empty)'}"
            )
        unknown = [c for c in header if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
        if unknown:
            raise CalibrationError(
                f"{csv_path} has unknown column(s) {', '.join(unknown)}; known: "
                f"{', '.join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)}"
            )
        present_box = [c for c in BOX_COLUMNS if c in header]
        if present_box and len(present_box) != len(BOX_COLUMNS):
            raise CalibrationError(f"{csv_path} needs all of the box columns {', '.join(BOX_COLUMNS)} or none")
        samples = []
        for row in reader:
            if not any((v or "").strip() for v in row.values() if isinstance(v, str)):
                continue  # a blank line
            if None in row:
                raise CalibrationError(f"{csv_path} line {reader.line_num} has more cells than the header")
            samples.append(_parse_row(folder, row, reader.line_num))
    if not samples:
        raise CalibrationError(f"{csv_path} holds no samples")
    return samples


# -------------------------------------------------------------------- fit --


def _rmse(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(errors))))


def fit_scale_offset(estimated: ArrayLike, measured: ArrayLike, fit_offset: bool = True) -> tuple[float, float]:
    """Least-squares (scale, offset_m) with measured ~ scale * estimated + offset_m.

    With fewer than two distinct estimates (or `fit_offset=False`) only the scale is fitted.
    """
    est = np.asarray(estimated, dtype=float).reshape(-1)
    mea = np.asarray(measured, dtype=float).reshape(-1)
    if est.size != mea.size:
        raise CalibrationError(f"{est.size} estimated distances but {mea.size} measured ones")
    if est.size == 0:
        raise CalibrationError("no sample to fit a depth calibration to")
    if not (np.all(np.isfinite(est)) and np.all(np.isfinite(mea))):
        raise CalibrationError("the distances to fit must all be finite")
    if np.any(est <= 0) or np.any(mea <= 0):
        raise CalibrationError("the distances to fit must all be positive")
    if fit_offset and float(np.ptp(est)) > DISTINCT_ESTIMATES_M:
        design = np.column_stack([est, np.ones_like(est)])
        (scale, offset), *_ = np.linalg.lstsq(design, mea, rcond=None)
        scale, offset = float(scale), float(offset)
    else:
        scale, offset = float(est @ mea / (est @ est)), 0.0
    if not scale > 0:
        raise CalibrationError(
            f"the fitted scale is {scale:.3f}: the estimates do not grow with the measured distances; "
            "check the labels, or fit the scale alone (no offset)"
        )
    return scale, offset + 0.0  # no -0.0


# -------------------------------------------------------------- calibrate --


def _decode(path: Path) -> np.ndarray:
    return check_image(read_image(path))


def sample_frame(sample: CalibrationSample, image: np.ndarray, settings: Settings, model: RobotModel) -> CameraFrame:
    """The frame the robot would have reported for this sample: standing, head at the sample's angles."""
    joints = posture(STANDING_POSTURE)
    joints.update({"HeadYaw": sample.head_yaw_rad, "HeadPitch": sample.head_pitch_rad})
    height, width = image.shape[:2]
    # The robot's calibrated camera where it has a camera file, as its adapter would report it.
    calibrated = cameras_of(settings.robot.camera_file).get(sample.camera)
    intrinsics = (
        calibrated.scaled_to(width, height) if calibrated else default_camera_model(settings.camera, width, height)
    )
    return CameraFrame(
        camera=sample.camera,  # type: ignore[arg-type]
        image_rgb=image,
        intrinsics=intrinsics,
        capture_time_s=0.0,
        joints_rad=joints,
        base_odometry=BasePose(0.0, 0.0, 0.0),
        T_base_camera=T_base_camera(model, sample.camera, joints),
    )


class _Estimators:
    """The uncalibrated estimator for a camera and support height, built once each."""

    def __init__(self, perception: PerceptionSettings) -> None:
        self.perception = perception
        self._built: dict[tuple[str, float | None], DepthEstimator] = {}

    def backend(self, camera: str) -> str:
        return self.perception.depth_top if camera == "top" else self.perception.depth_bottom

    def get(self, camera: str, support_height_m: float | None) -> DepthEstimator:
        from backend.perception.factory import build_depth

        backend = self.backend(camera)
        uses_plane = backend in PLANE_BACKENDS
        height = (
            (self.perception.support_height_m if support_height_m is None else support_height_m) if uses_plane else None
        )
        key = (camera, height)
        if key not in self._built:
            settings = self.perception
            if height is not None and height != settings.support_height_m:
                settings = settings.model_copy(update={"support_height_m": height})
            try:
                self._built[key] = build_depth(settings, camera, calibrated=False)
            except (PepperGraspError, OSError) as error:
                raise CalibrationError(
                    f"cannot build the {backend} depth estimator for the {camera} camera: {error}"
                ) from error
        return self._built[key]


class _LazyLook:
    """The configured target look, built the first time a sample without a box needs it."""

    def __init__(self, perception: PerceptionSettings) -> None:
        self.perception = perception
        self._look = None

    def best(self, image: np.ndarray) -> Detection | None:
        if self._look is None:
            from backend.perception.factory import build_look

            try:
                self._look = build_look(self.perception)
            except (PepperGraspError, OSError) as error:
                raise CalibrationError(
                    f"samples without a box need the configured detector ({self.perception.detector}): {error}"
                ) from error
        return self._look.look(image).best


def _box_fits(box: Sequence[float], image: np.ndarray) -> bool:
    height, width = image.shape[:2]
    return box[2] <= width and box[3] <= height


def calibrate(
    folder: str | Path,
    settings: Settings | None = None,
    cameras: Iterable[str] = CAMERAS,
    fit_offset: bool = True,
) -> list[CalibrationFit]:
    """A fit per requested camera that has samples in the dataset (a camera without any is left out)."""
    settings = settings or Settings()
    wanted = tuple(dict.fromkeys(cameras))
    for camera in wanted:
        if camera not in CAMERAS:
            raise CalibrationError(f"camera must be 'top' or 'bottom', not {camera!r}")
    samples = load_samples(folder)
    present = [c for c in wanted if any(s.camera == c for s in samples)]
    if not present:
        raise CalibrationError(f"{Path(folder) / SAMPLES_FILE} has no sample for the {' or '.join(wanted)} camera")
    estimators = _Estimators(settings.perception)
    if len(wanted) > 1:  # both cameras asked for: calibrate those that can be, leave multi-view ones as they are
        present = [c for c in present if estimators.backend(c) not in MULTI_VIEW_BACKENDS] or present
    for camera in present:
        if estimators.backend(camera) in MULTI_VIEW_BACKENDS:
            raise CalibrationError(
                f"the {camera} camera's depth is {estimators.backend(camera)}, which needs two looks from different "
                f"poses: one image per sample cannot calibrate it. Set [perception] depth_{camera} to a single-image "
                f"method (support-plane, fused, depth-anything-v2) or leave the {camera} camera out (--camera)"
            )
    model = load_urdf(URDF_PATH)
    look = _LazyLook(settings.perception)
    fits = []
    for camera in present:
        estimated: list[float] = []
        measured: list[float] = []
        skipped: list[tuple[str, str]] = []
        for sample in (s for s in samples if s.camera == camera):
            try:
                image = _decode(sample.path)
            except (OSError, PepperGraspError) as error:
                skipped.append((sample.image, f"the image does not decode: {error}"))
                continue
            if sample.box_xyxy_px is not None:
                if not _box_fits(sample.box_xyxy_px, image):
                    h, w = image.shape[:2]
                    skipped.append((sample.image, f"the box {sample.box_xyxy_px} reaches outside the {w}x{h} image"))
                    continue
                detection = Detection(settings.perception.target_label, 1.0, sample.box_xyxy_px)
            else:
                try:
                    found = look.best(image)
                except CalibrationError:
                    raise
                except PepperGraspError as error:
                    skipped.append((sample.image, f"the detector failed: {error}"))
                    continue
                if found is None:
                    skipped.append(
                        (sample.image, f"no box given and the detector confirms no {settings.perception.target_label}")
                    )
                    continue
                detection = found
            estimator = estimators.get(camera, sample.support_height_m)
            try:
                distance = estimator.estimate(sample_frame(sample, image, settings, model), detection).distance_m
            except PepperGraspError as error:
                skipped.append((sample.image, f"no depth: {error}"))
                continue
            if not (math.isfinite(distance) and distance > 0):
                skipped.append((sample.image, f"no depth: the estimate is {distance}"))
                continue
            estimated.append(distance)
            measured.append(sample.distance_m)
        if not estimated:
            reasons = "; ".join(f"{image}: {reason}" for image, reason in skipped[:5])
            raise CalibrationError(f"no usable sample for the {camera} camera ({reasons})")
        scale, offset = fit_scale_offset(estimated, measured, fit_offset)
        est, mea = np.asarray(estimated), np.asarray(measured)
        fits.append(
            CalibrationFit(
                camera,
                scale,
                offset,
                len(estimated),
                _rmse(est - mea),
                _rmse(scale * est + offset - mea),
                skipped,
                estimators.backend(camera),
            )
        )
    return fits


# ------------------------------------------------------------------ write --


def section_name(camera: str) -> str:
    return f"depth_calibration_{camera}"


def write_calibration(config_file: str | Path, fits: Sequence[CalibrationFit]) -> Settings:
    """Set each fit's camera's `scale` and `offset_m` in the TOML file, keeping everything else as it is.

    The file is created when missing. The result is validated as settings before it replaces the old
    file; the settings it gives are returned.
    """
    path = Path(config_file)
    for fit in fits:
        if fit.camera not in CAMERAS:
            raise CalibrationError(f"camera must be 'top' or 'bottom', not {fit.camera!r}")
        try:
            DepthCalibration(scale=fit.scale, offset_m=fit.offset_m)
        except pydantic.ValidationError:
            raise CalibrationError(
                f"the {fit.camera} camera's fit (scale {fit.scale:.4f}, offset {fit.offset_m:+.3f} m) is outside "
                "what the settings take (scale > 0, offset within 1 m): check the dataset, or fit the scale alone"
            ) from None

    def edit(document) -> None:
        perception = document.get("perception")
        if perception is None:
            document.add("perception", tomlkit.table(is_super_table=True))
            perception = document["perception"]
        if not isinstance(perception, MutableMapping):
            raise CalibrationError(f"{path}: perception is not a table")
        for fit in fits:
            name = section_name(fit.camera)
            created = name not in perception
            if created:
                perception.add(name, tomlkit.table())
            section = perception[name]
            if not isinstance(section, MutableMapping):
                raise CalibrationError(f"{path}: perception.{name} is not a table")
            section["scale"] = round(fit.scale, 6)
            section["offset_m"] = round(fit.offset_m, 6) + 0.0
            if created:
                section.add(tomlkit.nl())  # a blank line before whatever follows

    return rewrite_settings(path, edit)


def multi_view_cameras(settings: Settings, cameras: Iterable[str] = CAMERAS) -> list[str]:
    """Cameras whose depth method needs two looks: one image per sample cannot calibrate them."""
    return [c for c in cameras if _Estimators(settings.perception).backend(c) in MULTI_VIEW_BACKENDS]


def rewrite_settings(config_file: str | Path, edit: Callable[[Any], None]) -> Settings:
    """Apply `edit` to the TOML settings document (created when missing), keeping everything else as it is;
    the result must load as settings before it replaces the old file, atomically."""
    path = Path(config_file)
    if path.exists():
        try:
            document = tomlkit.parse(path.read_text(encoding="utf-8"))
        except (tomlkit.exceptions.TOMLKitError, UnicodeDecodeError) as error:
            raise CalibrationError(f"{path} is not valid TOML: {error}") from None
    else:
        document = tomlkit.document()
    edit(document)
    text = tomlkit.dumps(document).rstrip("\n") + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as f:
            f.write(text)
        try:
            load_settings(temporary)
        except (pydantic.ValidationError, ValueError) as error:
            raise CalibrationError(f"{path} would not load as settings after the update: {error}") from None
        os.chmod(temporary, path.stat().st_mode & 0o7777 if path.exists() else 0o644)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
    return load_settings(path)
