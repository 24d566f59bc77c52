"""Build the configured detector, target look and per-camera depth estimator from `[perception]`.

`sim-oracle` backends read the simulator's ground truth and need its `truth` handle: they exist for
tests and ablations, and refuse to be built without one.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from backend.config import PerceptionSettings
from backend.errors import DetectorConfigError
from backend.pepper import CAMERAS
from backend.perception.depth import CalibratedDepth, DepthEstimator, FusedDepth, SupportPlaneDepth, TwoViewDepth
from backend.perception.detection import Detector
from backend.perception.look import TargetLook
from backend.perception.oracles import GroundTruthSource
from backend.perception.support_plane import SupportPlane

# Depth Anything networks by (folder, max_depth, input size): large, so built once per process.
_SHARED_DEPTH_ANYTHING: dict[tuple, Any] = {}
_SHARED_LOCK = threading.Lock()

ZOOM_SCORE_FLOOR = 0.05  # crops report scores down to this, so a weak confirmation still counts


def _needs_truth(truth: GroundTruthSource | None, what: str) -> GroundTruthSource:
    if truth is None:
        raise DetectorConfigError(
            f"the sim-oracle {what} reads the simulator's ground truth: it runs only in simulation"
        )
    return truth


def _resolve_label(labels: list[str], wanted: str) -> str:
    for label in labels:
        if label.casefold() == wanted.strip().casefold():
            return label
    raise DetectorConfigError(f"the detector has no class {wanted!r}; it knows {sorted(set(labels))}")


BACKGROUND_LABELS = frozenset({"???", "background"})  # label-map entries that are no class
ORACLE_LABELS = ("Bottle",)  # what the simulator's truth boxes
_LABELS: dict[tuple[str, str], list[str]] = {}


def detector_labels(settings: PerceptionSettings) -> list[str]:
    """The classes the configured detector knows, as its label map spells them: what a session may fetch. The
    simulator's oracle knows the one kind its truth tracks."""
    if settings.detector == "sim-oracle":
        return list(ORACLE_LABELS)
    key = (settings.detector, settings.detector_model_path)
    with _SHARED_LOCK:
        if key not in _LABELS:
            if settings.detector == "ssd-oidv4":  # the label map ships beside the weights: no model loaded
                from backend.perception.ssd_mobilenet import MODEL_NAME
                from models.registry import load_label_map

                labels = load_label_map(MODEL_NAME)
            elif settings.detector == "centernet-coco":
                from backend.perception.centernet import COCO_LABELS

                labels = list(COCO_LABELS)
            else:
                labels = list(getattr(build_detector(settings), "labels", ()))
            _LABELS[key] = [label for label in labels if label not in BACKGROUND_LABELS]
        return list(_LABELS[key])


def resolve_target_label(settings: PerceptionSettings, wanted: str) -> str:
    """`wanted` spelt as the detector's label map spells it (any case), or DetectorConfigError listing the classes."""
    return _resolve_label(detector_labels(settings), wanted)


def build_detector(
    settings: PerceptionSettings,
    truth: GroundTruthSource | None = None,
    tiles: bool | None = None,
    score_min: float | None = None,
) -> Detector:
    score = settings.search_score_min if score_min is None else score_min
    path = settings.detector_model_path
    if settings.detector == "ssd-oidv4":
        from backend.perception.ssd_mobilenet import SsdMobilenetDetector

        return SsdMobilenetDetector(
            model_path=Path(path).expanduser() if path else None,
            score_threshold=score,
            tiles=settings.tiles if tiles is None else tiles,
        )
    if settings.detector == "centernet-coco":
        from backend.perception.centernet import CenterNetDetector

        return CenterNetDetector(model_path=Path(path).expanduser() if path else None, score_threshold=score)
    if settings.detector == "sim-oracle":
        from backend.perception.oracles import SegmentationDetector

        return SegmentationDetector(_needs_truth(truth, "detector"), label=settings.target_label)
    if not path:
        raise DetectorConfigError(
            f"detector {settings.detector!r} needs [perception] detector_model_path (a local file)"
        )
    if settings.detector == "yolo":
        from backend.perception.yolo import YoloDetector

        return YoloDetector(Path(path).expanduser(), score_threshold=score)
    from backend.perception.yolo import OnnxYoloDetector

    return OnnxYoloDetector(Path(path).expanduser(), score_threshold=score)


def build_look(settings: PerceptionSettings, truth: GroundTruthSource | None = None) -> TargetLook:
    """The detector for whole frames and, for crops, the same model without tiles and with a low score floor."""
    detector = build_detector(settings, truth)
    if settings.detector == "sim-oracle":  # the segmentation is exact: nothing to confirm
        return TargetLook(detector, settings.target_label, settings.search_score_min, settings.confirm_score_min, ())
    labels = getattr(detector, "labels", None)
    if labels:
        _resolve_label(list(labels), settings.target_label)
    zoom = build_detector(settings, truth, tiles=False, score_min=ZOOM_SCORE_FLOOR) if settings.zoom_factors else None
    return TargetLook(
        detector,
        settings.target_label,
        settings.search_score_min,
        settings.confirm_score_min,
        settings.zoom_factors,
        zoom,
    )


def build_depth(
    settings: PerceptionSettings,
    camera: str,
    truth: GroundTruthSource | None = None,
    calibrated: bool = True,
    support: SupportPlane | None = None,
) -> DepthEstimator:
    """The depth estimator configured for `camera` ("top" or "bottom"), with its calibration applied. The
    plane-based ones read `support` (shared by the cameras and the planner; else the configured height)."""
    if camera not in CAMERAS:
        raise ValueError(f"camera must be 'top' or 'bottom', not {camera!r}")
    backend = settings.depth_top if camera == "top" else settings.depth_bottom
    estimator: DepthEstimator
    plane = support if support is not None else SupportPlane(settings.support_height_m)
    if backend == "fused":
        estimator = FusedDepth(plane, settings.pixel_error_px, settings.tilt_error_rad, settings.odometry_error_m)
    elif backend == "support-plane":  # chosen when the table's height is known: its configured plane is trusted
        estimator = SupportPlaneDepth(plane, settings.pixel_error_px, settings.tilt_error_rad)
    elif backend == "two-view":
        estimator = TwoViewDepth(settings.pixel_error_px, odometry_noise_m=settings.odometry_error_m)
    elif backend == "depth-anything-v2":
        from backend.errors import DepthError
        from backend.perception.depth_anything import DepthAnythingDepth

        if not settings.depth_anything_model_dir:
            raise DepthError(
                "depth-anything-v2 needs [perception] depth_anything_model_dir: a local folder holding the "
                "Depth-Anything-V2-Metric-Indoor -hf checkpoint"
            )
        max_depth = (
            settings.depth_anything_max_depth_top_m if camera == "top" else settings.depth_anything_max_depth_bottom_m
        )
        key = (str(settings.depth_anything_model_dir), max_depth, settings.depth_anything_input_size_px)
        with _SHARED_LOCK:  # one network per configuration: the app's depth view and the planner share it
            if key not in _SHARED_DEPTH_ANYTHING:
                _SHARED_DEPTH_ANYTHING[key] = DepthAnythingDepth(
                    settings.depth_anything_model_dir,
                    max_depth_m=max_depth,
                    input_size_px=settings.depth_anything_input_size_px,
                )
            estimator = _SHARED_DEPTH_ANYTHING[key]
    else:
        from backend.perception.oracles import GroundTruthDepth

        return GroundTruthDepth(_needs_truth(truth, "depth"))
    if not calibrated:
        return estimator
    calibration = settings.depth_calibration_top if camera == "top" else settings.depth_calibration_bottom
    return CalibratedDepth(estimator, calibration.scale, calibration.offset_m)
