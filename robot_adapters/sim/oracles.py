"""Perception oracles from the simulator's ground truth: for tests and ablations only, never the product.

`SegmentationDetector` boxes the bottle exactly from the segmentation mask of the frame the
adapter rendered last, so depth and planning can be measured apart from detection errors.
"""

from __future__ import annotations

import numpy as np

from backend.perception.detection import Detection, check_image
from robot_adapters.sim.session import GroundTruth

BODY_ID_MASK = (1 << 24) - 1  # pybullet packs the link index above the body id


class SegmentationDetector:
    name = "sim-oracle"

    def __init__(self, truth: GroundTruth, label: str = "Bottle", min_pixels: int = 4) -> None:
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
        rows, cols = np.nonzero((mask & BODY_ID_MASK) == self._truth.bottle_body)
        if len(rows) < self._min_pixels:
            return []
        box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
        return [Detection(self._label, 1.0, box)]
