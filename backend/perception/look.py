"""One look for the target: detect in the frame, then confirm each candidate in zoomed crops of it.

A detector's score for a small object in a whole frame is noisy, and look-alikes (vases) score as
high as a far bottle. Cropping around the candidate and running the detector again shows it larger;
a bottle keeps its score there, a look-alike mostly does not. The look score is the mean of the
frame score and the crop scores; a candidate is confirmed when it reaches `confirm_score_min`.
Measured on rendered scenes up to 1 m (SSD, zooms 2x and 3x): bottles 0.40 or more, vases at most 0.38.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.perception.detection import Detection, Detector, check_image

MIN_CROP_SIDE_PX = 48  # smaller crops upsample the detector's input too far to mean anything
MATCH_IOU = 0.3  # a crop's box is the candidate's when they overlap this much


@dataclass(frozen=True)
class LookResult:
    detections: tuple[Detection, ...]  # everything the detector saw in the frame, any label
    candidates: tuple[Detection, ...]  # target-label boxes above the search score, scored as a look, best first
    confirmed: tuple[Detection, ...]  # candidates whose look score reaches the confirmation score

    @property
    def best(self) -> Detection | None:
        return self.confirmed[0] if self.confirmed else None


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def zoom_window(box: Sequence[float], factor: float, width_px: int, height_px: int) -> tuple[int, int, int, int]:
    """A square crop `factor` times the box's longer side, centred on it, shifted to stay inside the image."""
    x0, y0, x1, y1 = box
    side = min(max(factor * max(x1 - x0, y1 - y0), MIN_CROP_SIDE_PX), width_px, height_px)
    side_px = int(round(side))
    left = int(round(min(max((x0 + x1 - side) / 2, 0.0), width_px - side_px)))
    top = int(round(min(max((y0 + y1 - side) / 2, 0.0), height_px - side_px)))
    return left, top, left + side_px, top + side_px


class TargetLook:
    """Find the target label in a frame: `detector` for the frame, `zoom_detector` (no tiling) for the crops."""

    def __init__(
        self,
        detector: Detector,
        target_label: str,
        search_score_min: float = 0.3,
        confirm_score_min: float = 0.4,
        zoom_factors: Sequence[float] = (2.0, 3.0),
        zoom_detector: Detector | None = None,
    ) -> None:
        if not 0 < search_score_min < 1 or not 0 < confirm_score_min < 1:
            raise ValueError("look scores must lie in (0, 1)")
        if any(f <= 1.0 for f in zoom_factors):
            raise ValueError(f"zoom factors must be above 1 (a crop larger than the box), got {list(zoom_factors)}")
        self.detector = detector
        self.zoom_detector = zoom_detector or detector
        self.target_label = target_label.casefold()
        self.search_score_min = search_score_min
        self.confirm_score_min = confirm_score_min
        self.zoom_factors = tuple(zoom_factors)

    def is_target(self, detection: Detection) -> bool:
        return detection.label.casefold() == self.target_label

    def crop_score(self, image: np.ndarray, candidate: Detection, factor: float) -> float:
        """The target's best score in a crop around the candidate, among boxes that are the candidate's."""
        height, width = image.shape[:2]
        left, top, right, bottom = zoom_window(candidate.box_xyxy_px, factor, width, height)
        best = 0.0
        for found in self.zoom_detector.detect(image[top:bottom, left:right]):
            x0, y0, x1, y1 = found.box_xyxy_px
            if (
                self.is_target(found)
                and iou((x0 + left, y0 + top, x1 + left, y1 + top), candidate.box_xyxy_px) >= MATCH_IOU
            ):
                best = max(best, found.score)
        return best

    def look(self, image_rgb: np.ndarray) -> LookResult:
        image = check_image(image_rgb)
        detections = tuple(self.detector.detect(image))
        scored = []
        for d in detections:
            if not self.is_target(d) or d.score < self.search_score_min:
                continue
            scores = [d.score] + [self.crop_score(image, d, f) for f in self.zoom_factors]
            scored.append(Detection(d.label, float(np.mean(scores)), d.box_xyxy_px))
        scored.sort(key=lambda d: d.score, reverse=True)
        confirmed = tuple(d for d in scored if d.score >= self.confirm_score_min)
        return LookResult(detections, tuple(scored), confirmed)
