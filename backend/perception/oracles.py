"""Perception backends that read the simulator's ground truth: for tests and ablations only, never the
product. They see the world through `GroundTruthSource`, a small protocol the simulator's `GroundTruth`
fulfils, so perception never imports the simulator.

`SegmentationDetector` boxes the bottle exactly from the segmentation mask of the frame the adapter
rendered last, and `GroundTruthDepth` gives its true position (with noise if asked), so depth and
planning can be measured apart from perception errors.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from backend.perception.depth import TARGET_HEIGHT_FRACTION, DepthEstimate
from backend.perception.detection import Detection, check_image

BODY_ID_MASK = (1 << 24) - 1  # pybullet packs the link index above the body id


class GroundTruthSource(Protocol):
    """What the oracles read of the simulated world."""

    target_body: int  # the bottle's body id in the segmentation masks

    def last_segmentation(self) -> tuple[Any, Any, np.ndarray] | None:
        """(camera, capture time, mask) of the frame rendered last, or None before the first."""
        ...

    def target_point_in_base(self, height_fraction: float) -> np.ndarray:
        """A point on the bottle's axis, `height_fraction` of its height above its foot, in the base frame."""
        ...

    def target_height_m(self) -> float: ...

    def support_height_m(self) -> float:
        """The height of the surface the bottle stands on."""
        ...


class SegmentationDetector:
    name = "sim-oracle"

    def __init__(self, truth: GroundTruthSource, label: str = "Bottle", min_pixels: int = 4) -> None:
        self._truth = truth
        self._label = label
        self._min_pixels = min_pixels

    def detect(self, image_rgb: np.ndarray) -> list[Detection]:
        """The bottle's box in the last rendered frame (the image must be that frame's)."""
        check_image(image_rgb)
        last = self._truth.last_segmentation()
        if last is None:
            return []
        _, _, mask = last
        rows, cols = np.nonzero((mask & BODY_ID_MASK) == self._truth.target_body)
        if len(rows) < self._min_pixels:
            return []
        box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
        return [Detection(self._label, 1.0, box)]


class GroundTruthDepth:
    """The bottle's true position (its axis at mid-height), optionally with Gaussian range noise."""

    name = "sim-oracle"

    def __init__(self, truth: GroundTruthSource, noise_m: float = 0.0, seed: int = 0) -> None:
        self._truth = truth
        self._noise_m = noise_m
        self._rng = np.random.default_rng(seed)

    def estimate(self, frame, detection: Detection, history=()) -> DepthEstimate:
        """For the frame just taken: the truth is read now, so call it before the robot moves on."""
        point = self._truth.target_point_in_base(TARGET_HEIGHT_FRACTION)
        camera = frame.T_base_camera[:3, 3]
        distance = float(np.linalg.norm(point - camera))
        if self._noise_m:
            noisy = max(distance + float(self._rng.normal(0.0, self._noise_m)), 0.05)
            point = camera + (point - camera) * (noisy / distance)
            distance = noisy
        return DepthEstimate(
            point,
            distance,
            max(self._noise_m, 1e-3),
            self.name,
            self._truth.target_height_m(),
            self._truth.support_height_m(),
        )
