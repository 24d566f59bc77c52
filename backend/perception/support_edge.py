"""The front edge of the surface an object stands on (a table top), from one frame and the surface's height.

Grasping from a table means standing square to its edge: coming in at a slant runs the base into a
table leg and leaves the object out of reach. The edge is found in the image as where the surface's
colour ends below the object: the surface is sampled beside the object's foot; each image column is
scanned down from there for the first place the surface colour gives way for several pixels; a line
is fitted to those places (RANSAC, so that other objects and the surface's own texture do not pull
it). The line's ends, back-projected onto the plane at the surface's height, give the edge in the
base frame; of the lines found, the one nearest the object's foot is its edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from backend.errors import EdgeNotFound, GeometryError
from backend.geometry.rays import intersect_plane
from backend.perception.detection import Detection, check_image
from robot_adapters.interface import CameraFrame

COLUMN_STEP_PX = 2
SAMPLE_GAP_PX = 3  # the surface is sampled this far beside the object's box ...
SAMPLE_WIDTH_PX = 12  # ... over this width on each side ...
SAMPLE_ROWS_PX = 4  # ... and this many rows above its foot
MIN_RUN_PX = 7  # a colour change must last this long down the column: texture lines do not
MIN_COLOUR_DISTANCE = 30.0  # RGB distance from the surface colour that counts as "not the surface"
SPREAD_FACTOR = 3.5  # ... or this many (robust) standard deviations of the sampled surface, if larger ...
MAX_COLOUR_DISTANCE = 80.0  # ... but never more: a busy sample must not hide the edge
RANSAC_ITERATIONS = 200
INLIER_TOLERANCE_PX = 2.0
MIN_INLIERS = 12
MIN_SPAN_FRACTION = 0.2  # of the image width: a shorter line is a corner of something, not an edge
MAX_LINES = 2
MIN_INSIDE_M = 0.01  # a line the object does not stand clearly inside of is not its surface's edge


@dataclass(frozen=True)
class SupportEdge:
    point_base_m: NDArray[np.float64]  # the point of the edge nearest the object
    direction_base: NDArray[np.float64]  # unit, horizontal, along the edge
    normal_base: NDArray[np.float64]  # unit, horizontal, out of the surface towards the camera's side
    inside_m: float  # how far in from the edge the object stands
    inliers: int
    line_px: tuple[tuple[float, float], tuple[float, float]]  # the fitted segment's ends in the image

    @property
    def facing_rad(self) -> float:
        """The base heading that looks square across the edge, into the surface."""
        return math.atan2(-float(self.normal_base[1]), -float(self.normal_base[0]))


def surface_colour(image: np.ndarray, box: Detection) -> tuple[NDArray[np.float64], float]:
    """Median colour of the surface beside the object's foot, and the distance that counts as another colour."""
    height, width = image.shape[:2]
    x0, _, x1, y1 = (int(round(v)) for v in box.box_xyxy_px)
    rows = slice(max(y1 - SAMPLE_ROWS_PX, 0), min(y1, height))
    patches = []
    for lo, hi in (
        (x0 - SAMPLE_GAP_PX - SAMPLE_WIDTH_PX, x0 - SAMPLE_GAP_PX),
        (x1 + SAMPLE_GAP_PX, x1 + SAMPLE_GAP_PX + SAMPLE_WIDTH_PX),
    ):
        lo, hi = max(lo, 0), min(hi, width)
        if hi > lo and rows.stop > rows.start:
            patches.append(image[rows, lo:hi].reshape(-1, 3).astype(float))
    if not patches:
        raise EdgeNotFound("the object's foot is at the image border: no surface beside it to sample")
    pixels = np.concatenate(patches)
    median = np.median(pixels, axis=0)
    # A robust spread: a shadow or another object's corner in the sample must not raise the threshold.
    spread = 1.4826 * float(np.median(np.linalg.norm(pixels - median, axis=1)))
    return median, min(max(MIN_COLOUR_DISTANCE, SPREAD_FACTOR * spread), MAX_COLOUR_DISTANCE)


def edge_candidates(image_rgb: np.ndarray, box: Detection) -> NDArray[np.float64]:
    """(u, v) pixels, one per column at most, where the surface colour ends below the object's foot row."""
    image = check_image(image_rgb)
    height, width = image.shape[:2]
    colour, threshold = surface_colour(image, box)
    other = np.linalg.norm(image.astype(float) - colour, axis=2) > threshold  # (H, W)
    x0, _, x1, y1 = box.box_xyxy_px
    beside = max(int(y1) - int(box.height_px // 2), 0)  # beside the object the surface may rise in the image
    points = []
    for u in range(0, width, COLUMN_STEP_PX):
        start = int(y1) if x0 <= u + 0.5 <= x1 else beside  # under the object: below its foot only
        column = other[start:, u]
        surface_rows = np.flatnonzero(~column)
        if len(surface_rows) == 0:
            continue
        # first run of MIN_RUN_PX "other" pixels after the first surface pixel
        first = surface_rows[0]
        runs = np.convolve(column[first:].astype(int), np.ones(MIN_RUN_PX, dtype=int), mode="valid")
        hits = np.flatnonzero(runs == MIN_RUN_PX)
        if len(hits) == 0:
            continue
        v = start + first + int(hits[0])
        if v < height - 1:
            points.append((u + 0.5, v + 0.5))  # corner-based pixel coordinates, like boxes
    return np.array(points, dtype=float).reshape(-1, 2)


def fit_lines(points: NDArray[np.float64], rng: np.random.Generator, width_px: int) -> list[NDArray[np.float64]]:
    """Up to MAX_LINES lines (each as its inlier points), best first, by RANSAC on the leftover points."""
    lines = []
    left = points
    for _ in range(MAX_LINES):
        if len(left) < MIN_INLIERS:
            break
        best: NDArray[np.bool_] | None = None
        for _ in range(RANSAC_ITERATIONS):
            a, b = left[rng.choice(len(left), 2, replace=False)]
            d = b - a
            norm = float(np.hypot(*d))
            if norm < 1e-6:
                continue
            normal = np.array([-d[1], d[0]]) / norm
            inliers = np.abs((left - a) @ normal) <= INLIER_TOLERANCE_PX
            if best is None or inliers.sum() > best.sum():
                best = inliers
        if best is None or best.sum() < MIN_INLIERS:
            break
        chosen = left[best]
        if np.ptp(chosen[:, 0]) < MIN_SPAN_FRACTION * width_px:
            break
        lines.append(chosen)
        left = left[~best]
    return lines


def _on_plane(frame: CameraFrame, pixel: NDArray[np.float64], height_m: float) -> NDArray[np.float64]:
    point, _ = intersect_plane(frame.ray_base(pixel), (0.0, 0.0, height_m), (0.0, 0.0, 1.0))
    return point


def find_support_edge(
    frame: CameraFrame,
    box: Detection,
    object_base_m: NDArray[np.float64],
    support_height_m: float,
    seed: int = 0,
) -> SupportEdge:
    """The edge of the surface under `box` nearest the object, in the frame's base frame."""
    points = edge_candidates(frame.image_rgb, box)
    lines = fit_lines(points, np.random.default_rng(seed), frame.image_rgb.shape[1])
    if not lines:
        raise EdgeNotFound(f"no straight surface edge below the object ({len(points)} edge pixels, none in a line)")
    foot = np.array([object_base_m[0], object_base_m[1], support_height_m], dtype=float)
    best: SupportEdge | None = None
    for inliers in lines:
        # Least squares through the inliers (orthogonal distances), then the inliers' extent along it.
        line = cv2.fitLine(inliers.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01).ravel().astype(float)
        along, centre = line[:2], line[2:]
        t = (inliers - centre) @ along
        ends = (centre + along * t.min(), centre + along * t.max())
        try:
            a, b = (_on_plane(frame, end, support_height_m) for end in ends)
        except GeometryError:
            continue
        direction = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
        normal = np.array([-direction[1], direction[0], 0.0])
        if float(normal @ (frame.T_base_camera[:3, 3] - a)) < 0:  # out of the surface: towards the camera
            normal = -normal
        inside = float((a - foot) @ normal)
        nearest = a + direction * float((foot - a) @ direction)
        edge = SupportEdge(nearest, direction, normal, inside, len(inliers), (tuple(ends[0]), tuple(ends[1])))
        if inside > MIN_INSIDE_M and (best is None or inside < best.inside_m):  # the object stands inside it
            best = edge
    if best is None:
        raise EdgeNotFound("the lines found below the object do not bound the surface it stands on")
    return best
