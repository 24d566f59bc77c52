"""The text printed on one object, read from a crop around its box.

Read as a whole frame, a drug name 12 px tall in a VGA image is too small for the text detector; read from a
crop around the box that holds it, enlarged, it is found. Reads come back in the whole image's pixels, so
`object_query.select` matches them to the same boxes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from backend.config import TextReadingSettings
from backend.perception.detection import Detection, box_iou, check_image
from backend.perception.text_match import fold
from backend.perception.text_reader import TextRead, TextReader

SAME_READ_IOU = 0.5  # two reads of one text overlapping this much are one print read twice


def crop_around(
    box_xyxy_px: Sequence[float], image_shape: tuple[int, ...], margin_fraction: float
) -> tuple[int, int, int, int] | None:
    """The box widened by `margin_fraction` of its size on each side, clipped to the image; None if empty."""
    height, width = image_shape[:2]
    x0, y0, x1, y1 = (float(v) for v in box_xyxy_px)
    if not all(np.isfinite([x0, y0, x1, y1])) or x1 <= x0 or y1 <= y0:
        return None
    mx, my = margin_fraction * (x1 - x0), margin_fraction * (y1 - y0)
    left, top = max(0, int(np.floor(x0 - mx))), max(0, int(np.floor(y0 - my)))
    right, bottom = min(width, int(np.ceil(x1 + mx))), min(height, int(np.ceil(y1 + my)))
    if right <= left or bottom <= top:
        return None
    return left, top, right, bottom


def read_on_box(
    reader: TextReader, image_rgb: np.ndarray, box_xyxy_px: Sequence[float], settings: TextReadingSettings
) -> list[TextRead]:
    """The texts read around one box, best first, boxes in `image_rgb`'s pixels ([] for a box too small)."""
    image = check_image(image_rgb)
    crop = crop_around(box_xyxy_px, image.shape, settings.object_margin_fraction)
    if crop is None:
        return []
    left, top, right, bottom = crop
    if min(right - left, bottom - top) < settings.object_min_side_px:
        return []
    reads = reader.read(np.ascontiguousarray(image[top:bottom, left:right]), settings.object_detect_side_px)
    return [
        TextRead(
            r.text,
            r.score,
            (r.box_xyxy_px[0] + left, r.box_xyxy_px[1] + top, r.box_xyxy_px[2] + left, r.box_xyxy_px[3] + top),
        )
        for r in reads
    ]


def read_on_objects(
    reader: TextReader, image_rgb: np.ndarray, detections: Sequence[Detection], settings: TextReadingSettings
) -> list[TextRead]:
    """The texts read around each detection, in one list (an object's reads fall inside its own box)."""
    reads: list[TextRead] = []
    for detection in detections:
        reads += read_on_box(reader, image_rgb, detection.box_xyxy_px, settings)
    return reads


def merged(reads: Sequence[TextRead]) -> list[TextRead]:
    """The reads with repeats dropped (one text read twice where two reads overlap), best first."""
    kept: list[TextRead] = []
    for read in sorted(reads, key=lambda r: -r.score):
        same = [k for k in kept if fold(k.text) == fold(read.text)]
        if same and float(np.max(box_iou(read.box_xyxy_px, [k.box_xyxy_px for k in same]))) >= SAME_READ_IOU:
            continue
        kept.append(read)
    return kept


def read_scene(
    reader: TextReader, image_rgb: np.ndarray, objects: Sequence[Detection], settings: TextReadingSettings
) -> list[TextRead]:
    """Every text of an image: read whole, then around each small object (best-scored first, at most
    `object_reads_max`), without repeats, best first."""
    image = check_image(image_rgb)
    area = float(image.shape[0] * image.shape[1])
    small = [d for d in objects if d.width_px * d.height_px <= settings.object_max_area_fraction * area]
    small.sort(key=lambda d: -d.score)
    reads = list(reader.read(image))
    reads += read_on_objects(reader, image, small[: settings.object_reads_max], settings)
    return merged(reads)
