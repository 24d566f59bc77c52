"""An object the operator clicked, of a class or of none, found again in later frames by how it looks.

The click's cut (`click_segment`) gives the object's pixels. Its appearance is kept as a patch (the pixels of
its box, for template matching, renewed at every look that finds it again, since range and view change as the
robot drives in) and as hue-saturation histograms: the first cut's (fixed) and the latest look's. A later frame
is searched where the target is expected (the track's point, projected) and where the patch matches best at a
few scales, along the last look's ray; each place is cut out again from where the click was in the object's box,
no wider than the object measured, and the cut whose colours match best, above `min_similarity`, is the object.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.config import ClickSegmentSettings, ClickTrackSettings
from backend.errors import TargetRejected
from backend.perception.click_segment import Segment, plane_window, segment_at
from backend.perception.detection import Detection

HUE_BINS, SATURATION_BINS = 18, 8
MIN_VALUE = 30  # darker pixels have no hue worth comparing


def colour_histogram(image_rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The hue-saturation histogram of the masked pixels, summing to 1."""
    import cv2

    hsv = cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2HSV)
    lit = mask & (hsv[:, :, 2] >= MIN_VALUE)
    if not lit.any():
        lit = mask
    hist = cv2.calcHist([hsv], [0, 1], lit.astype(np.uint8), [HUE_BINS, SATURATION_BINS], [0, 180, 0, 256])
    total = float(hist.sum())
    return (hist / total).astype(np.float32) if total > 0 else hist.astype(np.float32)


def histogram_similarity(a: np.ndarray, b: np.ndarray) -> float:
    """1 for the same colours, 0 for none shared (one minus the Bhattacharyya distance)."""
    import cv2

    return float(1.0 - cv2.compareHist(a, b, cv2.HISTCMP_BHATTACHARYYA))


def template_peaks(
    image_rgb: np.ndarray, patch_rgb: np.ndarray, scales: Sequence[float], count: int
) -> list[tuple[tuple[float, float], float, float]]:
    """The `count` best places (centre in pixels, score, scale) where `patch_rgb`, resized by one of `scales`,
    matches the image (normalised cross-correlation), no two within half a patch of each other."""
    import cv2

    height, width = image_rgb.shape[:2]
    found: list[tuple[tuple[float, float], float, float, float]] = []  # centre, score, scale, patch half-width
    for scale in scales:
        ph, pw = int(round(patch_rgb.shape[0] * scale)), int(round(patch_rgb.shape[1] * scale))
        if ph < 6 or pw < 6 or ph >= height or pw >= width:
            continue
        patch = cv2.resize(patch_rgb, (pw, ph), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
        scores = cv2.matchTemplate(image_rgb, patch, cv2.TM_CCOEFF_NORMED)
        scores = np.nan_to_num(scores, nan=-1.0)
        for _ in range(count):
            _, best, _, (x, y) = cv2.minMaxLoc(scores)
            found.append(((x + pw / 2, y + ph / 2), float(best), scale, pw / 2))
            scores[max(0, y - ph // 2) : y + ph // 2 + 1, max(0, x - pw // 2) : x + pw // 2 + 1] = -1.0
    kept: list[tuple[tuple[float, float], float, float]] = []
    for centre, score, scale, half in sorted(found, key=lambda f: -f[1]):
        if all(np.hypot(centre[0] - c[0], centre[1] - c[1]) > half for c, _, _ in kept):
            kept.append((centre, score, scale))
        if len(kept) == count:
            break
    return kept


@dataclass
class ClickedObject:
    """What the clicked object looks like: the first cut's colours (fixed) and the latest patch (renewed)."""

    histogram: np.ndarray
    patch_rgb: np.ndarray
    box_xyxy_px: tuple[float, float, float, float]  # in the frame the patch was taken from
    last_histogram: np.ndarray | None = None  # the colours of the latest look's cut (None: the first cut's)
    # Where in its box the cut was seeded, as fractions of the box: a match of the patch is cut out from the same
    # place (a cup's or a mug's box centre can be the wall behind its opening, not the object).
    seed_fraction: tuple[float, float] = (0.5, 0.5)
    width_m: float | None = None  # as wide as the last look that measured its range saw it

    @classmethod
    def from_segment(cls, image_rgb: np.ndarray, segment: Segment, seed_px: Sequence[float]) -> ClickedObject:
        box = segment.box_xyxy_px
        return cls(
            colour_histogram(image_rgb, segment.mask),
            _patch(image_rgb, box),
            box,
            seed_fraction=_fraction(box, seed_px),
        )

    def seed_in(self, box: Sequence[float]) -> tuple[float, float]:
        """The seed's place in another box of the object."""
        fx, fy = self.seed_fraction
        return box[0] + fx * (box[2] - box[0]), box[1] + fy * (box[3] - box[1])


def _fraction(box: Sequence[float], point: Sequence[float]) -> tuple[float, float]:
    width, height = max(box[2] - box[0], 1e-6), max(box[3] - box[1], 1e-6)
    fx = min(max((point[0] - box[0]) / width, 0.0), 1.0)
    fy = min(max((point[1] - box[1]) / height, 0.0), 1.0)
    return fx, fy


def _patch(image_rgb: np.ndarray, box: Sequence[float]) -> np.ndarray:
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    return np.ascontiguousarray(image_rgb[y0:y1, x0:x1])


class ClickedLook:
    """Finds the clicked object in a frame (a CameraFrame) by its appearance, as a box with no class."""

    def __init__(self, target: ClickedObject, segment: ClickSegmentSettings, track: ClickTrackSettings) -> None:
        self.target = target
        self.segment_settings = segment
        self.settings = track

    def find(
        self,
        frame,
        expected_px: tuple[float, float] | None,
        support_height_m: float,
        label: str,
        region_xyxy_px: Sequence[float] | None = None,
        widest_px: float | None = None,
    ) -> Detection | None:
        """The object's box in `frame`, scored by how well its colours match (None when nothing matches).

        `expected_px`: where the track puts it; `region_xyxy_px`: where it can be at all (the last look's ray
        seen from here), the patch matched there only (None: anywhere); `widest_px`: the widest the object can
        show (from its measured width at the range expected), a wider cut having taken in its neighbours."""
        image = frame.image_rgb
        height, width = image.shape[:2]
        places: list[tuple[float, float]] = []
        if expected_px is not None and 0 <= expected_px[0] < width and 0 <= expected_px[1] < height:
            places.append(expected_px)
        left, top = 0, 0
        searched = image
        if region_xyxy_px is not None:
            ph, pw = self.target.patch_rgb.shape[:2]
            x0, y0, x1, y1 = region_xyxy_px
            left, top = max(0, int(x0 - pw)), max(0, int(y0 - ph))
            right, bottom = min(width, int(x1 + pw) + 1), min(height, int(y1 + ph) + 1)
            searched = np.ascontiguousarray(image[top:bottom, left:right]) if right > left and bottom > top else None
        if searched is not None:
            s = self.settings
            ph, pw = self.target.patch_rgb.shape[:2]
            for (u, v), score, scale in template_peaks(searched, self.target.patch_rgb, s.match_scales, s.match_places):
                if score >= s.min_match_score:
                    half_w, half_h = scale * pw / 2, scale * ph / 2
                    box = (u + left - half_w, v + top - half_h, u + left + half_w, v + top + half_h)
                    places.append(self.target.seed_in(box))
        best: tuple[float, Segment, float, tuple[float, float], np.ndarray] | None = None  # and the cut's colours
        for place in places:
            cut = self._cut(frame, place, support_height_m, widest_px)
            if cut is None:
                continue
            colours = colour_histogram(image, cut.mask)
            similarity = self._similarity(colours)
            off = 0.0 if expected_px is None else float(np.hypot(place[0] - expected_px[0], place[1] - expected_px[1]))
            if similarity < self.settings.min_similarity:
                continue
            # Among cuts that match about as well, the one where the track expects the object.
            if (
                best is None
                or similarity > best[0] + self.settings.similarity_tie
                or (similarity > best[0] - self.settings.similarity_tie and off < best[2])
            ):
                best = (similarity, cut, off, place, colours)
        if best is None:
            return None
        similarity, cut, _, place, colours = best
        self.target.last_histogram = colours
        self.target.patch_rgb = _patch(image, cut.box_xyxy_px)
        self.target.box_xyxy_px = cut.box_xyxy_px
        self.target.seed_fraction = _fraction(cut.box_xyxy_px, place)
        return Detection(label, similarity, cut.box_xyxy_px)

    def _similarity(self, colours: np.ndarray) -> float:
        """How well a cut's colours match the object's: the first cut's, or the latest look's where those match
        better (the light on it changes as the robot drives round it; a cut far off shows it blurred)."""
        first = histogram_similarity(self.target.histogram, colours)
        last = self.target.last_histogram
        return first if last is None else max(first, histogram_similarity(last, colours))

    def _cut(
        self, frame, place: tuple[float, float], support_height_m: float, widest_px: float | None
    ) -> Segment | None:
        placed = plane_window(frame, place, support_height_m, self.segment_settings)
        window, widest = placed if placed is not None else (None, None)
        if widest_px is not None:
            widest = widest_px if widest is None else min(widest, widest_px)
        try:
            return segment_at(frame.image_rgb, place, self.segment_settings, window, widest)
        except TargetRejected:
            return None
