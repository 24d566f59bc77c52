"""What stands on a table, with no class: the table's top found by its colours inside the table's box, and the
objects as what breaks it up.

A table's top is the largest stretch of one colour in the upper part of its detected box (its legs and the floor
lie below). The outline of that stretch, made convex, is the top as it would look bare; whatever lies inside the
outline and is not of the top's colours stands on it or in front of it. Each such blob, big enough to be an
object and small enough to fit a hand, is one object's box. This finds what a detector has no class for, or
boxes at scores too low to trust (a carton stood on end, a paper cup a table away), as places worth a closer look.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.perception.detection import Detection, check_image
from backend.perception_settings import TableTopSettings

OBJECT_LABEL = "object"  # a box on a table that no class names
HUE_BINS, SATURATION_BINS = 30, 32
DEFAULT_SETTINGS = TableTopSettings()  # `[perception.table_top]` as shipped


@dataclass(frozen=True)
class TableTop:
    objects: list[Detection]  # what stands on (or before) it, largest first
    outline_px: np.ndarray  # (N, 2) the convex outline of its top as seen, in the image's pixels


def objects_on_table(
    image_rgb: np.ndarray, table: Detection, settings: TableTopSettings = DEFAULT_SETTINGS
) -> list[Detection]:
    """The boxes of the objects standing on (or before) `table`'s top, in the image's pixels, largest first."""
    top = table_top(image_rgb, table, settings)
    return [] if top is None else top.objects


def table_top(
    image_rgb: np.ndarray, table: Detection, settings: TableTopSettings = DEFAULT_SETTINGS
) -> TableTop | None:
    """`table`'s top as seen (its outline) and the objects on it; None when no top shows in its box."""
    import cv2

    image = check_image(image_rgb)
    height, width = image.shape[:2]
    x0, y0, x1, y1 = (int(round(v)) for v in table.box_xyxy_px)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    hsv = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_RGB2HSV)
    rows, cols = hsv.shape[:2]
    upper = np.zeros((rows, cols), np.uint8)  # the middle of the box's upper part: its top, in most views
    upper[
        int(settings.top_rows[0] * rows) : max(int(settings.top_rows[1] * rows), 1), cols // 5 : max(4 * cols // 5, 1)
    ] = 1
    hist = cv2.calcHist([hsv], [0, 1], upper, [HUE_BINS, SATURATION_BINS], [0, 180, 0, 256])
    hist /= max(float(hist.sum()), 1.0)
    hue_bin = np.minimum(hsv[:, :, 0].astype(int) * HUE_BINS // 180, HUE_BINS - 1)
    saturation_bin = np.minimum(hsv[:, :, 1].astype(int) * SATURATION_BINS // 256, SATURATION_BINS - 1)
    probability = hist[hue_bin, saturation_bin]
    top_coloured = (probability >= settings.top_probability_min).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    top_coloured = cv2.morphologyEx(top_coloured, cv2.MORPH_CLOSE, kernel)
    # The legs and the apron share the top's colours: opened away (they are thin), the top's outline is its own.
    legs_off = cv2.morphologyEx(
        top_coloured, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * settings.leg_px + 1,) * 2)
    )
    count, labels, stats, _ = cv2.connectedComponentsWithStats(legs_off, connectivity=8)
    if count <= 1:
        return None
    top = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    contours, _ = cv2.findContours((labels == top).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    top_mask = top_coloured
    hull = cv2.convexHull(np.vstack(contours))
    outline = np.zeros_like(top_mask)
    cv2.fillPoly(outline, [hull], 1)
    on_top = outline & (1 - top_mask)
    opened = cv2.morphologyEx(
        on_top, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * settings.open_px + 1,) * 2)
    )
    # One object's print and board break into pieces: pieces this close are one object.
    joined = cv2.morphologyEx(
        opened, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * settings.join_px + 1,) * 2)
    )
    count, _, stats, _ = cv2.connectedComponentsWithStats(joined, connectivity=8)
    area_max = settings.max_area_share * (x1 - x0) * (y1 - y0)
    found = []
    for i in range(1, count):
        left, top_px, w, h, area = (int(v) for v in stats[i])
        if settings.min_area_px <= area <= area_max:
            box = (float(x0 + left), float(y0 + top_px), float(x0 + left + w), float(y0 + top_px + h))
            found.append((area, Detection(OBJECT_LABEL, 0.5, box)))
    objects = [d for _, d in sorted(found, key=lambda pair: -pair[0])]
    return TableTop(objects, hull.reshape(-1, 2).astype(float) + np.array([x0, y0], float))


def tops_of_tables(
    image_rgb: np.ndarray, tables: Sequence[Detection], settings: TableTopSettings = DEFAULT_SETTINGS
) -> tuple[list[Detection], list[np.ndarray]]:
    """The objects on each of `tables` (one box per object where two tables' boxes overlap), and each top's
    outline."""
    boxes: list[Detection] = []
    outlines = []
    for table in tables:
        top = table_top(image_rgb, table, settings)
        if top is None:
            continue
        outlines.append(top.outline_px)
        for found in top.objects:
            if not any(_overlap(found, b) > 0.5 for b in boxes):
                boxes.append(found)
    return boxes, outlines


def _overlap(a: Detection, b: Detection) -> float:
    ax0, ay0, ax1, ay1 = a.box_xyxy_px
    bx0, by0, bx1, by1 = b.box_xyxy_px
    inter = max(0.0, min(ax1, bx1) - max(ax0, bx0)) * max(0.0, min(ay1, by1) - max(ay0, by0))
    return inter / max(min((ax1 - ax0) * (ay1 - ay0), (bx1 - bx0) * (by1 - by0)), 1e-9)
