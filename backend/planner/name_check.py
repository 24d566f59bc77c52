"""The text a session's target must bear ("the box that says Ibuprofen"), checked on the close looks.

From afar the print is a few pixels tall and nothing reads it, so the search finds the class alone; each close
look of the bottom camera reads the frame (`object_text`) and finds the object whose print holds the text
(`object_query.select`, `text_match`). The object bearing it becomes the target even where the track was on a
look-alike beside it; a look where none bears it counts against the object the track is on, and after
`max_unread_looks` of them that object is set aside: the search goes on elsewhere, and later looks leave it out.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.config import Settings
from backend.errors import DetectorConfigError
from backend.perception.detection import Detection, Detector
from backend.perception.factory import build_detector
from backend.perception.object_query import SUPPORT_LABELS, ObjectQuery, select, texts_on
from backend.perception.object_text import merged, read_on_box, read_scene
from backend.perception.text_match import text_similarity
from backend.perception.text_reader import TextRead, TextReader, build_text_reader
from backend.perception_settings import TextReadingSettings


@dataclass(frozen=True)
class BoxReading:
    box: Detection
    similarity: float  # how wholly the box's print holds the wanted text (0-1)
    read: str  # what was read on it, its reads joined


Cut = Callable[[tuple[float, float]], "Detection | None"]  # the object cut out of the frame under a pixel


@dataclass
class NameCheck:
    text: str  # what the target bears, as the operator wrote it
    reader: TextReader
    settings: TextReadingSettings
    proposer: Detector | None = None  # boxes of any class at a low score: where to read (None: the look's only)
    verified: bool = False  # a close look found the text on the object the track is on
    found_in_last_look: bool = False  # the last close look found an object bearing it (measured or not)
    unread_looks: int = 0  # close looks since the last that found it
    best: BoxReading | None = None  # the tracked object's best reading so far (for the refusal's message)
    set_aside_odom: list[NDArray[np.float64]] = field(default_factory=list)  # objects read and found not to be it

    def find(
        self,
        image_rgb: np.ndarray,
        detections: Sequence[Detection],
        regions: Sequence[tuple[float, float, float, float]],
        cut: Cut,
        label: str,
    ) -> tuple[Detection | None, list[TextRead]]:
        """The object bearing the text in one frame, as a box of class `label`, and every text read.

        The frame is read whole, around each small object detected (by the look, and by `proposer` at a low
        score) and around `regions` (where the track expects
        the target: a standing carton's print runs up it, small, and the detector often boxes no carton at all).
        The object is the detected box that holds the print (`object_query.select`), else the object cut out under
        the print's middle."""
        proposed = [] if self.proposer is None else self.proposer.detect(image_rgb)
        objects = [d for d in [*detections, *proposed] if d.label.casefold() not in SUPPORT_LABELS]
        reads = read_scene(self.reader, image_rgb, objects, self.settings)
        for region in regions:
            reads += read_on_box(self.reader, image_rgb, region, self.settings)
        reads = merged(reads)
        match = select(ObjectQuery(None, self.text), objects, reads, self.settings.match_min_similarity)
        if match is None:
            return None, reads
        if match.label is not None:
            return Detection(label, match.score, match.box_xyxy_px), reads
        x0, y0, x1, y1 = match.box_xyxy_px
        under = cut(((x0 + x1) / 2, (y0 + y1) / 2))
        return (None if under is None else Detection(label, match.score, under.box_xyxy_px)), reads

    def reading_on(self, box: Detection, reads: Sequence[TextRead]) -> BoxReading:
        """What `box` bears among the reads, and how wholly that holds the text."""
        on_it = texts_on(box, reads)
        joined = " ".join(r.text for r in on_it)
        similarity = max([text_similarity(self.text, r.text) for r in on_it] + [text_similarity(self.text, joined)])
        return BoxReading(box, round(similarity, 3), joined)

    def looked(self, on_tracked: BoxReading | None, found: bool) -> None:
        """One close look done: `found` when a box bore the text and the track took it; else what the object the
        track expects bore (None: no box of it)."""
        if found:
            self.verified, self.unread_looks = True, 0
            return
        self.unread_looks += 1
        if on_tracked is not None and (self.best is None or on_tracked.similarity > self.best.similarity):
            self.best = on_tracked

    def set_aside(self, point_odom: NDArray[np.float64]) -> None:
        """The object at `point_odom` (odometry frame) does not bear the text: leave it out from now on."""
        self.set_aside_odom.append(np.asarray(point_odom, dtype=float))
        self.restart()

    def is_set_aside(self, point_odom: NDArray[np.float64]) -> bool:
        radius = self.settings.set_aside_radius_m
        return any(float(np.linalg.norm(point_odom[:2] - p[:2])) <= radius for p in self.set_aside_odom)

    def restart(self) -> None:
        """A new object to check (the track restarted)."""
        self.verified, self.unread_looks, self.best = False, 0, None

    def why_not(self) -> str:
        """Why the object looked at is not taken for the named one, with the figures."""
        if self.best is None or not self.best.read:
            return f"no print read on it in {self.unread_looks} close looks"
        return (
            f"its print reads {self.best.read!r} ({self.best.similarity:.2f} of {self.text!r}, "
            f"{self.settings.match_min_similarity:.2f} needed) in {self.unread_looks} close looks"
        )


def name_check(settings: Settings, text: str, truth: Any | None = None) -> NameCheck:
    """The check for a session asked for an object by its print: the text checked as a target's text is
    (`ObjectQuery`), read by the configured reader; DetectorConfigError when either is not fit."""
    query = ObjectQuery(label=None, text=text)
    reader = build_text_reader(settings.perception.text)
    if reader is None:
        raise DetectorConfigError(
            f'reading {text!r} on the target needs a text reader: [perception.text] reader is "none"'
        )
    assert query.text is not None
    text = settings.perception.text
    proposer = build_detector(settings.perception, truth, tiles=False, score_min=text.proposal_score_min)
    return NameCheck(query.text.strip(), reader, text, proposer)
