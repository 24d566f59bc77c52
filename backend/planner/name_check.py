"""The text a session's target must bear ("the box that says Ibuprofen"), checked on the close looks.

From afar the print is a few pixels tall and nothing reads it, so the search finds the class alone; each close
look of the bottom camera reads the print on every candidate box (`object_text.read_on_box`) and keeps the ones
whose print holds the text (`text_match`). A box bearing it becomes the target even where the track was on a
look-alike beside it; a look where none bears it counts against the object the track is on, and after
`max_unread_looks` of them that object is set aside: the search goes on elsewhere, and later looks leave it out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from backend.config import Settings
from backend.errors import DetectorConfigError
from backend.perception.detection import Detection
from backend.perception.object_query import ObjectQuery
from backend.perception.object_text import read_on_box
from backend.perception.text_match import text_similarity
from backend.perception.text_reader import TextReader, build_text_reader
from backend.perception_settings import TextReadingSettings


@dataclass(frozen=True)
class BoxReading:
    box: Detection
    similarity: float  # how wholly the box's print holds the wanted text (0-1)
    read: str  # what was read on it, its reads joined


@dataclass
class NameCheck:
    text: str  # what the target bears, as the operator wrote it
    reader: TextReader
    settings: TextReadingSettings
    verified: bool = False  # a close look found the text on the object the track is on
    unread_looks: int = 0  # close looks since the last that found it
    best: BoxReading | None = None  # the tracked object's best reading so far (for the refusal's message)
    set_aside_odom: list[NDArray[np.float64]] = field(default_factory=list)  # objects read and found not to be it

    def read(self, image_rgb: np.ndarray, boxes: Sequence[Detection]) -> list[BoxReading]:
        """Each box's print, read around it, in the boxes' order."""
        readings = []
        for box in boxes:
            reads = read_on_box(self.reader, image_rgb, box.box_xyxy_px, self.settings)
            joined = " ".join(r.text for r in sorted(reads, key=lambda r: (r.box_xyxy_px[1], r.box_xyxy_px[0])))
            similarity = max([text_similarity(self.text, r.text) for r in reads] + [text_similarity(self.text, joined)])
            readings.append(BoxReading(box, round(similarity, 3), joined))
        return readings

    def bearing_it(self, readings: Sequence[BoxReading]) -> list[Detection]:
        """The boxes whose print holds the text, most wholly first."""
        held = [r for r in readings if r.similarity >= self.settings.match_min_similarity]
        return [r.box for r in sorted(held, key=lambda r: -r.similarity)]

    def looked(self, readings: Sequence[BoxReading], found: bool) -> None:
        """One close look done: `found` when a box bore the text and the track took it."""
        if found:
            self.verified, self.unread_looks = True, 0
            return
        self.unread_looks += 1
        if readings and (self.best is None or readings[0].similarity > self.best.similarity):
            self.best = readings[0]  # the box nearest where the track expects the target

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


def name_check(settings: Settings, text: str) -> NameCheck:
    """The check for a session asked for an object by its print: the text checked as a target's text is
    (`ObjectQuery`), read by the configured reader; DetectorConfigError when either is not fit."""
    query = ObjectQuery(label=None, text=text)
    reader = build_text_reader(settings.perception.text)
    if reader is None:
        raise DetectorConfigError(
            f'reading {text!r} on the target needs a text reader: [perception.text] reader is "none"'
        )
    assert query.text is not None
    return NameCheck(query.text.strip(), reader, settings.perception.text)
