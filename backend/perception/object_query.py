"""Which object in an image an operator asks for: a class of the detector, the text printed on it, or both.

"Box" that says "Ibuprofen" is the detector's boxes of class Box, each with the texts read inside it, the one
whose texts hold "Ibuprofen" best (`text_match`). A text with no class is looked for on every detected object,
and where no detected object carries it, the text's own box is the match (an object no class covers, found by
its print). Matching is a pure function of the detections and the texts read: no model runs here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.errors import DetectorConfigError
from backend.perception.detection import Detection
from backend.perception.text_match import MAX_TEXT_CHARS, best_similarity, fold, text_similarity
from backend.perception.text_reader import TextRead

MAX_LABEL_CHARS = 100
# Furniture things stand on, in the label maps of the detectors offered (OpenImages, COCO): a text asked for with
# no class is looked for on what stands on them, never on them, unless the class itself is asked for.
SUPPORT_LABELS = frozenset({"table", "desk", "chair", "dining table", "bed", "couch", "bench", "shelf"})


@dataclass(frozen=True)
class ObjectQuery:
    """What to fetch: `label`, a class of the detector's label map (None: any), and/or `text` printed on it."""

    label: str | None = None
    text: str | None = None

    def __post_init__(self) -> None:
        for name, value, limit in (("label", self.label, MAX_LABEL_CHARS), ("text", self.text, MAX_TEXT_CHARS)):
            if value is None:
                continue
            if not isinstance(value, str) or not value.strip() or len(value) > limit or not value.isprintable():
                raise DetectorConfigError(f"a target's {name} is 1 to {limit} printable characters, got {value!r}")
        if self.label is None and self.text is None:
            raise DetectorConfigError("a target needs a class, a text printed on it, or both")
        if self.text is not None and not fold(self.text):
            raise DetectorConfigError(f"a target's text needs a letter or a digit, got {self.text!r}")

    def resolved(self, labels: Sequence[str]) -> ObjectQuery:
        """The query with its class spelt as the detector's label map spells it, or DetectorConfigError listing
        the classes there are."""
        if self.label is None:
            return self
        for known in labels:
            if known.casefold() == self.label.strip().casefold():
                return ObjectQuery(known, self.text)
        raise DetectorConfigError(f"the detector has no class {self.label!r}; it knows {sorted(set(labels))}")

    def label_matches(self, label: str) -> bool:
        return self.label is None or label.casefold() == self.label.strip().casefold()


@dataclass(frozen=True)
class ObjectMatch:
    label: str | None  # None: an object found by its text alone, that no detected box holds
    text: str  # what was read on it (its reads joined), "" when nothing was
    score: float  # the detector's score times the text's similarity (where a text was asked for)
    box_xyxy_px: tuple[float, float, float, float]


def texts_on(box: Detection, reads: Sequence[TextRead]) -> list[TextRead]:
    """The texts read inside a detection's box, in reading order (top to bottom, then left to right)."""
    inside = [r for r in reads if box.contains(r.centre_px)]
    return sorted(inside, key=lambda r: (r.box_xyxy_px[1], r.box_xyxy_px[0]))


# A text asked for with no class is taken to name the object it is printed on only where it spans this share of
# the object's extent along the way it runs: a drug name spans 0.6-0.9 of its carton's seen face on, and a
# detection three times wider than the name is a group of objects or a stray box (the label bench's wrong picks),
# where the print itself locates the object better.
MIN_TEXT_WIDTH_SHARE = 0.4
HELD_SHARE_TIE = 0.05  # two boxes holding this nearly as much of the print hold it alike


def _encloses(outer: tuple[float, float, float, float], inner: tuple[float, float, float, float]) -> bool:
    """Whether `outer` holds all of `inner` and is larger: a box drawn round several objects holds each of theirs."""
    holds = outer[0] <= inner[0] and outer[1] <= inner[1] and outer[2] >= inner[2] and outer[3] >= inner[3]
    return holds and tuple(outer) != tuple(inner)


def _matched(query_text: str, on_it: Sequence[TextRead], min_similarity: float) -> tuple[float, float, float, float]:
    """The box of the reads on an object that hold the wanted text (all of them when only their join does)."""
    matched = [r for r in on_it if text_similarity(query_text, r.text) >= min_similarity] or list(on_it)
    boxes = np.array([r.box_xyxy_px for r in matched], dtype=float)
    return (*boxes[:, :2].min(axis=0), *boxes[:, 2:].max(axis=0))


def _spanned_share(text_box: Sequence[float], box: Detection) -> float:
    """How much of the object's extent the print spans, along the way it runs: across for a line of print,
    up for a name printed up a carton stood on end."""
    width, height = text_box[2] - text_box[0], text_box[3] - text_box[1]
    return width / box.width_px if width >= height else height / box.height_px


def _held_share(text_box: Sequence[float], box: Sequence[float]) -> float:
    """How much of the print's box lies inside the object's box."""
    width = min(text_box[2], box[2]) - max(text_box[0], box[0])
    height = min(text_box[3], box[3]) - max(text_box[1], box[1])
    area = (text_box[2] - text_box[0]) * (text_box[3] - text_box[1])
    return max(width, 0.0) * max(height, 0.0) / area if area > 0 else 1.0


def select(
    query: ObjectQuery, detections: Sequence[Detection], reads: Sequence[TextRead], min_similarity: float
) -> ObjectMatch | None:
    """The object the query asks for, the best of those that qualify, or None.

    A class alone picks its best-scoring object. A text is printed on its object, so of the boxes that carry it
    the match holds the print most wholly (a stray box half over the carton, or a neighbour's box overlapping
    it, holds only part of the name), then is the innermost (a box drawn round several cartons holds each of
    theirs), then scores best. A text with no class is never looked for on furniture, nor on a box it spans
    less than MIN_TEXT_WIDTH_SHARE of; where no box carries it, the print itself is the match.
    """
    candidates: list[ObjectMatch] = []
    held: list[float] = []  # per candidate, the share of the wanted print inside its box
    for detection in detections:
        if not query.label_matches(detection.label):
            continue
        if query.label is None and detection.label.casefold() in SUPPORT_LABELS:
            continue
        on_it = texts_on(detection, reads)
        score = detection.score
        if query.text is not None:
            similarity = best_similarity(query.text, [r.text for r in on_it])
            if similarity < min_similarity:
                continue
            printed = _matched(query.text, on_it, min_similarity)
            if query.label is None and _spanned_share(printed, detection) < MIN_TEXT_WIDTH_SHARE:
                continue
            held.append(_held_share(printed, detection.box_xyxy_px))
            score *= similarity
        candidates.append(
            ObjectMatch(detection.label, " ".join(r.text for r in on_it), round(score, 4), detection.box_xyxy_px)
        )
    if query.text is not None and candidates:
        most = max(held)
        wholly = [c for c, h in zip(candidates, held, strict=True) if h >= most - HELD_SHARE_TIE]
        candidates = [c for c in wholly if not any(_encloses(c.box_xyxy_px, o.box_xyxy_px) for o in wholly)]
    best = max(candidates, key=lambda c: c.score, default=None)
    if best is not None or query.label is not None or query.text is None:
        return best
    # A text asked for with no class, on no detected object: the text itself, where it is printed.
    scored = [(best_similarity(query.text, [r.text]), r) for r in reads]
    fitting = [(s * r.score, r) for s, r in scored if s >= min_similarity]
    if not fitting:
        return None
    score, read = max(fitting, key=lambda pair: pair[0])
    return ObjectMatch(None, read.text, round(score, 4), read.box_xyxy_px)
