"""Metric depth from one image with Depth Anything V2 (transformers), and a robust depth read in a box.

Depth Anything V2's metric models predict, per pixel, the depth Z along the optical axis (not the
distance along the viewing ray), as sigmoid(head) * max_depth. The indoor models are trained with
max_depth = 20 m on Hypersim; on another camera the scale is off, which the reference tuned by
setting max_depth to 13 m for Pepper's bottom camera (a global scale of 0.65): `max_depth_m` does
that, and `scale` / `offset_m` apply a further per-camera linear calibration
(depth = scale * model + offset).

The weights are never fetched here: the model folder is a transformers ("-hf") checkpoint, e.g.
depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf (Apache-2.0; the Base and Large
checkpoints are CC-BY-NC-4.0), downloaded once on a machine with internet.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.errors import DepthError, GeometryError
from backend.geometry.mapping import image_to_camera_px
from backend.geometry.rays import height_on_vertical
from backend.perception.depth import UP, DepthEstimate, Observation
from backend.perception.detection import Detection, check_image
from backend.util.images import resize
from robot_adapters.interface import CameraFrame

METHOD = "depth-anything-v2"
DEFAULT_INPUT_SIZE_PX = 252  # shorter side of the network input: fast on a CPU
RELEASED_INPUT_SIZE_PX = 518  # what the released checkpoints are run at: slower, sharper
PATCH_SIZE_PX = 14  # DINOv2 patch: both input sides are multiples of it
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
SUGGESTED_FOLDER_NAME = "depth-anything-v2-metric-indoor-small-hf"
CHECKPOINT_ID = "depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf"
ML_EXTRA_HINT = "pip install -e '.[ml]'"

# The box read: the central strip of the box, where a narrow upright object is most likely to be.
STRIP_WIDTH_FRACTION = 0.4  # inner 40 % of the box width
STRIP_TOP_FRACTION = 0.2  # from 20 % ...
STRIP_BOTTOM_FRACTION = 0.8  # ... to 80 % of the box height, below the cap and above the support
MIN_NEAR_FRACTION = 0.1  # a nearer cluster holding less of the strip is noise, not the object
MIN_DEPTH_STEP_FRACTION = 0.1  # two clusters are object and background when this far apart (of the near depth)
ROBUST_SIGMA_PER_MAD = 1.4826  # standard deviation of a normal distribution per median absolute deviation
MODEL_RELATIVE_ERROR_FRACTION = 0.1  # one-sigma error of a metric monocular depth, a fraction of the depth


def _missing_folder_message(model_dir: Path, what: str) -> str:
    return (
        f"Depth Anything V2 model folder {model_dir} {what}. Get the transformers ('-hf') checkpoint on a machine "
        f"with internet: `hf download {CHECKPOINT_ID} --local-dir {SUGGESTED_FOLDER_NAME}` (huggingface_hub; "
        f"Apache-2.0), then copy that folder (config.json, model.safetensors, preprocessor_config.json) to "
        f"{model_dir}, or pass the folder's path; it is never downloaded at run time"
    )


@dataclass(frozen=True)
class BoxDepth:
    """What `read_box_depth` found: the object's depth Z and how the read went."""

    depth_m: float  # Z along the optical axis of the object's visible surface
    spread_m: float  # robust standard deviation of the values used
    num_pixels: int  # pixels used (the chosen cluster)
    near_fraction: float  # share of the strip's valid pixels in the chosen cluster (1.0: no split)


def strip_pixels(box_xyxy_px: Sequence[float], width_px: int, height_px: int) -> tuple[slice, slice]:
    """(rows, cols) of the box's central strip: pixels whose centres lie in it, at least the centre pixel."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy_px)
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise DepthError(f"depth-anything: the box {tuple(box_xyxy_px)} is empty or not finite")
    margin = 0.5 * (1.0 - STRIP_WIDTH_FRACTION) * (x1 - x0)
    xa, xb = x0 + margin, x1 - margin
    ya, yb = y0 + STRIP_TOP_FRACTION * (y1 - y0), y0 + STRIP_BOTTOM_FRACTION * (y1 - y0)

    def span(lo: float, hi: float, size: int) -> slice:
        first, last = math.ceil(lo - 0.5), math.floor(hi - 0.5)
        if last < first:  # narrower than a pixel: the pixel holding the middle
            first = last = math.floor(0.5 * (lo + hi))
        first, last = max(first, 0), min(last, size - 1)
        if last < first:
            raise DepthError(
                f"depth-anything: the box {tuple(box_xyxy_px)} lies outside the {width_px}x{height_px} image"
            )
        return slice(first, last + 1)

    return span(ya, yb, height_px), span(xa, xb, width_px)


def _robust_sigma(values: np.ndarray) -> float:
    return float(ROBUST_SIGMA_PER_MAD * np.median(np.abs(values - np.median(values))))


def nearer_cluster(values: np.ndarray) -> NDArray[np.float64]:
    """The nearer of two depth clusters when the values split into object and background, else all of them.

    The split is the one that maximises the between-cluster variance (Otsu's criterion on the sorted
    values); it is taken only when the nearer cluster holds at least MIN_NEAR_FRACTION of the values
    and the clusters' medians differ by at least MIN_DEPTH_STEP_FRACTION of the nearer one.
    """
    v = np.sort(np.asarray(values, dtype=float).ravel())
    n = v.size
    if n < 2:
        return v
    k = np.arange(1, n)
    cumulative = np.cumsum(v)[:-1]
    mean_near = cumulative / k
    mean_far = (v.sum() - cumulative) / (n - k)
    between = k * (n - k) * (mean_far - mean_near) ** 2
    split = int(k[np.argmax(between)])
    near, far = v[:split], v[split:]
    if split / n < MIN_NEAR_FRACTION:
        return v
    near_median = float(np.median(near))
    if float(np.median(far)) - near_median < MIN_DEPTH_STEP_FRACTION * max(near_median, 1e-6):
        return v
    return near


def read_box_depth(depth_map_m: np.ndarray, box_xyxy_px: Sequence[float]) -> BoxDepth:
    """The depth of the object in a box: the median of the nearer cluster of the box's central strip.

    Why not the centre pixel (the reference's read): the centre of a narrow or transparent bottle's box
    often shows the wall behind it, and one pixel carries all of the model's pixel noise. Why the
    central strip (inner 40 % of the width, 20-80 % of the height): it drops the box corners, which
    for an upright bottle are background, and the cap and the support surface. Why the nearer
    cluster: what is left is the object plus background seen beside it, and the object is in front of
    its background; a plain median of the strip would read the background whenever that fills more than
    half the strip, and a fixed low percentile reads the near tail of the object's own noise (and of
    a nearer clutter edge). The median of the nearer cluster is neither, and falls back to the median
    of the whole strip when the strip shows one surface only.
    """
    depth = np.asarray(depth_map_m, dtype=float)
    if depth.ndim != 2:
        raise DepthError(f"depth-anything: a depth map is (H, W), not {depth.shape}")
    rows, cols = strip_pixels(box_xyxy_px, depth.shape[1], depth.shape[0])
    strip = depth[rows, cols].ravel()
    valid = strip[np.isfinite(strip) & (strip > 0.0)]
    if valid.size == 0:
        raise DepthError(f"depth-anything: no positive depth in the central strip of box {tuple(box_xyxy_px)}")
    cluster = nearer_cluster(valid)
    return BoxDepth(
        depth_m=float(np.median(cluster)),
        spread_m=_robust_sigma(cluster),
        num_pixels=int(cluster.size),
        near_fraction=float(cluster.size / valid.size),
    )


def network_input_size(
    image_hw_px: tuple[int, int], shorter_side_px: int, multiple_px: int = PATCH_SIZE_PX
) -> tuple[int, int]:
    """(h, w) of the network input: the shorter side near `shorter_side_px`, aspect kept, both multiples of 14."""
    height, width = image_hw_px
    ratio = shorter_side_px / min(height, width)

    def fit(side: float) -> int:
        return max(multiple_px, int(round(side / multiple_px)) * multiple_px)

    return fit(height * ratio), fit(width * ratio)


def _import_transformers() -> Any:
    try:
        import torch
        from transformers import AutoImageProcessor, AutoModelForDepthEstimation
    except ImportError as exc:
        raise ImportError(f"DepthAnythingDepth needs torch and transformers ({exc}): {ML_EXTRA_HINT}") from exc
    return torch, AutoModelForDepthEstimation, AutoImageProcessor


class DepthAnythingDepth:
    """Depth Anything V2 (metric) from a local transformers folder; `estimate` reads a box robustly.

    `max_depth_m` replaces the checkpoint's max_depth (a global scale), `scale` and `offset_m` calibrate
    per camera (depth = scale * model + offset), `input_size_px` is the network input's shorter side
    (None: the image processor's own size, 518 px for the released checkpoints); without an image
    processor in the folder the image is resized (bicubic) and ImageNet-normalised here. `device` defaults to
    CUDA when available.
    """

    name = METHOD

    def __init__(
        self,
        model_dir: str | Path,
        max_depth_m: float | None = None,
        scale: float = 1.0,
        offset_m: float = 0.0,
        input_size_px: int | None = DEFAULT_INPUT_SIZE_PX,
        device: str | None = None,
    ) -> None:
        self.model_dir = Path(model_dir).expanduser()
        if not self.model_dir.is_dir():
            raise DepthError(_missing_folder_message(self.model_dir, "does not exist"))
        if not (self.model_dir / "config.json").is_file():
            raise DepthError(_missing_folder_message(self.model_dir, "has no config.json"))
        for name, value in (("scale", scale), ("offset_m", offset_m)):
            if not math.isfinite(value):
                raise DepthError(f"depth-anything: {name} must be finite, got {value}")
        if scale <= 0:
            raise DepthError(f"depth-anything: scale must be positive, got {scale}")
        if max_depth_m is not None and not (math.isfinite(max_depth_m) and max_depth_m > 0):
            raise DepthError(f"depth-anything: max_depth_m must be a positive distance, got {max_depth_m}")
        if input_size_px is not None and input_size_px < PATCH_SIZE_PX:
            raise DepthError(f"depth-anything: input_size_px must be at least {PATCH_SIZE_PX}, got {input_size_px}")
        torch, AutoModelForDepthEstimation, AutoImageProcessor = _import_transformers()
        self._torch = torch
        try:
            model = AutoModelForDepthEstimation.from_pretrained(self.model_dir, local_files_only=True)
        except ImportError as exc:
            raise ImportError(f"DepthAnythingDepth cannot build the model ({exc}): {ML_EXTRA_HINT}") from exc
        except Exception as exc:  # transformers and safetensors raise OSError, ValueError, SafetensorError, ...
            raise DepthError(
                f"depth-anything: {self.model_dir} is not a loadable transformers depth model "
                f"({type(exc).__name__}: {exc}); "
                + _missing_folder_message(self.model_dir, "must hold the -hf checkpoint")
            ) from exc
        config = model.config
        if getattr(config, "model_type", None) != "depth_anything":
            raise DepthError(
                f"depth-anything: {self.model_dir} holds a {config.model_type!r} model, not depth_anything"
            )
        if getattr(config, "depth_estimation_type", "relative") != "metric":
            raise DepthError(
                f"depth-anything: {self.model_dir} is a relative-depth model (it predicts disparity, not metres); "
                "use a Metric checkpoint such as " + CHECKPOINT_ID
            )
        self.trained_max_depth_m = float(config.max_depth)
        self.max_depth_m = float(max_depth_m) if max_depth_m is not None else self.trained_max_depth_m
        self.scale = float(scale)
        self.offset_m = float(offset_m)
        self.input_size_px = input_size_px
        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        self._model = model.to(self.device).eval()
        self._processor = None
        self._shorter_side_px = input_size_px or RELEASED_INPUT_SIZE_PX
        processor_config = self.model_dir / "preprocessor_config.json"
        if processor_config.is_file():
            try:
                self._processor = AutoImageProcessor.from_pretrained(self.model_dir, local_files_only=True)
                size = json.loads(processor_config.read_text()).get("size", {})
            except (OSError, ValueError) as exc:
                raise DepthError(
                    f"depth-anything: unreadable {processor_config} ({type(exc).__name__}: {exc})"
                ) from exc
            if input_size_px is None and isinstance(size, dict) and {"height", "width"} <= set(size):
                self._shorter_side_px = int(min(size["height"], size["width"]))
        self._lock = threading.Lock()

    @property
    def max_range_m(self) -> float:
        """The largest calibrated depth `dense` can return."""
        return max(self.scale * self.max_depth_m + self.offset_m, 0.0)

    def _pixel_values(self, image: np.ndarray) -> Any:
        torch = self._torch
        in_h, in_w = network_input_size(image.shape[:2], self._shorter_side_px)
        if self._processor is not None:
            size = {"height": in_h, "width": in_w}
            batch = self._processor(images=image, size=size, keep_aspect_ratio=False, return_tensors="pt")
            return batch["pixel_values"].to(self.device)
        resized = resize(image, (in_w, in_h), cubic=True).astype(np.float32)
        x = (resized / 255.0 - np.asarray(IMAGENET_MEAN, np.float32)) / np.asarray(IMAGENET_STD, np.float32)
        return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None].to(self.device)

    def model_depth(self, image_rgb: np.ndarray) -> NDArray[np.float32]:
        """(H, W) depth Z in metres as the model (with `max_depth_m`) predicts it, before calibration."""
        torch = self._torch
        image = check_image(image_rgb)
        pixel_values = self._pixel_values(image)
        with self._lock, torch.inference_mode():
            predicted = self._model(pixel_values=pixel_values).predicted_depth  # (1, h, w)
            full = torch.nn.functional.interpolate(
                predicted[:, None].float(), size=image.shape[:2], mode="bilinear", align_corners=False
            )[0, 0]
        depth = full.cpu().numpy() * np.float32(self.max_depth_m / self.trained_max_depth_m)
        return np.clip(depth, 0.0, self.max_depth_m)

    def dense(self, frame: CameraFrame) -> NDArray[np.float32]:
        """(H, W) calibrated metric depth Z of the frame, in [0, max_range_m] ([0, max_depth_m] uncalibrated)."""
        depth = self.scale * self.model_depth(frame.image_rgb) + np.float32(self.offset_m)
        return np.clip(depth, 0.0, self.max_range_m).astype(np.float32)

    def estimate(self, frame: CameraFrame, detection: Detection, history: Sequence[Observation] = ()) -> DepthEstimate:
        """Depth of the detection's axis point: the box read (`read_box_depth`) on the box-centre ray.

        The read is the visible surface's Z; the point reported is on the object's axis, half the box
        width further along the ray, like the other estimators. The uncertainty combines the spread of
        the depths used with MODEL_RELATIVE_ERROR_FRACTION of the depth (the model's own error, which
        no spread shows), converted to distance along the ray. `history` is not used.
        """
        return self.estimate_from_depth(frame, detection, self.dense(frame))

    def estimate_from_depth(self, frame: CameraFrame, detection: Detection, depth_map_m: np.ndarray) -> DepthEstimate:
        """`estimate` on a depth map already computed for this frame (e.g. by `dense`)."""
        return estimate_from_depth_map(frame, detection, depth_map_m, METHOD)


def estimate_from_depth_map(
    frame: CameraFrame, detection: Detection, depth_map_m: np.ndarray, method: str = METHOD
) -> DepthEstimate:
    """A DepthEstimate from a Z-depth map of the frame and a box (see `read_box_depth`)."""
    depth = np.asarray(depth_map_m)
    image_hw = frame.image_rgb.shape[:2]
    if depth.shape != image_hw:
        raise DepthError(f"depth-anything: a {depth.shape} depth map for a {image_hw} frame")
    read = read_box_depth(depth, detection.box_xyxy_px)
    camera = frame.intrinsics
    xc, yc = detection.centre_px
    try:
        surface_camera = camera.deproject(image_to_camera_px((xc, yc)), read.depth_m)
    except GeometryError as error:
        raise DepthError(f"depth-anything: {error}") from None
    range_surface = float(np.linalg.norm(surface_camera))
    ray_per_z = range_surface / read.depth_m  # distance along the ray per metre of Z
    radius_m = 0.5 * detection.width_px * read.depth_m / camera.fx_px
    distance = range_surface + radius_m
    point_camera = surface_camera / range_surface * distance
    T = frame.T_base_camera
    point_base = T[:3, :3] @ point_camera + T[:3, 3]
    spread_z = math.hypot(read.spread_m, MODEL_RELATIVE_ERROR_FRACTION * read.depth_m)
    uncertainty = ray_per_z * spread_z
    object_height = support_height = None
    try:  # the box's top and bottom rays on the object's axis
        foot = point_base - UP * float(point_base @ UP)
        _, y0, _, y1 = detection.box_xyxy_px
        top = height_on_vertical(frame.ray_base((xc, y0)), foot)
        bottom = height_on_vertical(frame.ray_base((xc, y1)), foot)
        if top > bottom:
            object_height, support_height = top - bottom, bottom
    except GeometryError:
        pass
    return DepthEstimate(point_base, distance, uncertainty, method, object_height, support_height)
