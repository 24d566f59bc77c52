"""The 2D detector interface: labelled boxes in image pixels, plus the checks and NMS every detector shares.

Pixel convention (OpenCV): x to the right, y down, (0, 0) the top-left corner of the top-left pixel,
so a box spanning the whole W x H image is (0, 0, W, H).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.errors import InvalidImageError

MIN_IMAGE_SIDE_PX = 16


@dataclass(frozen=True)
class Detection:
    label: str
    score: float  # in [0, 1]
    box_xyxy_px: tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max) in input-image pixels

    @property
    def width_px(self) -> float:
        return self.box_xyxy_px[2] - self.box_xyxy_px[0]

    @property
    def height_px(self) -> float:
        return self.box_xyxy_px[3] - self.box_xyxy_px[1]

    @property
    def centre_px(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.box_xyxy_px
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))

    @property
    def bottom_centre_px(self) -> tuple[float, float]:
        """Middle of the bottom edge: where an upright object meets its support."""
        x0, _, x1, y1 = self.box_xyxy_px
        return (0.5 * (x0 + x1), y1)

    def contains(self, point_px: ArrayLike) -> bool:
        x, y = np.asarray(point_px, dtype=float)[:2]
        x0, y0, x1, y1 = self.box_xyxy_px
        return bool(x0 <= x <= x1 and y0 <= y <= y1)


class Detector(Protocol):
    name: str

    def detect(self, image_rgb: np.ndarray) -> list[Detection]:
        """Detections in `image_rgb` ((H, W, 3) uint8 RGB), best first."""
        ...


def check_image(image: object) -> np.ndarray:
    """The image as a C-contiguous (H, W, 3) uint8 array, or InvalidImageError saying what is wrong."""
    if not isinstance(image, np.ndarray):
        raise InvalidImageError(f"an image must be a numpy array, not {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InvalidImageError(f"an image must have dtype uint8, not {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise InvalidImageError(f"an image must have shape (H, W, 3), not {image.shape}")
    height, width = image.shape[:2]
    if height == 0 or width == 0:
        raise InvalidImageError(f"the image is empty (shape {image.shape})")
    if height < MIN_IMAGE_SIDE_PX or width < MIN_IMAGE_SIDE_PX:
        raise InvalidImageError(f"the image is {width}x{height} px; each side must be at least {MIN_IMAGE_SIDE_PX} px")
    return np.ascontiguousarray(image)


def box_iou(box: ArrayLike, boxes: ArrayLike) -> NDArray[np.float64]:
    """Intersection over union of one (4,) xyxy box with each of (N, 4) boxes."""
    b = np.asarray(box, dtype=float)
    bs = np.asarray(boxes, dtype=float).reshape(-1, 4)
    w = np.clip(np.minimum(b[2], bs[:, 2]) - np.maximum(b[0], bs[:, 0]), 0.0, None)
    h = np.clip(np.minimum(b[3], bs[:, 3]) - np.maximum(b[1], bs[:, 1]), 0.0, None)
    inter = w * h
    area = max(b[2] - b[0], 0.0) * max(b[3] - b[1], 0.0)
    areas = np.clip(bs[:, 2] - bs[:, 0], 0.0, None) * np.clip(bs[:, 3] - bs[:, 1], 0.0, None)
    union = area + areas - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def nms(boxes: ArrayLike, scores: ArrayLike, iou_threshold: float) -> NDArray[np.intp]:
    """Greedy non-maximum suppression: indices of the kept boxes, best score first.

    A box is dropped when its IoU with an already kept, higher-scoring box exceeds `iou_threshold`.
    """
    bs = np.asarray(boxes, dtype=float).reshape(-1, 4)
    sc = np.asarray(scores, dtype=float).reshape(-1)
    if len(bs) != len(sc):
        raise ValueError(f"{len(bs)} boxes but {len(sc)} scores")
    order = np.argsort(-sc, kind="stable")
    keep: list[int] = []
    while order.size:
        best = int(order[0])
        keep.append(best)
        rest = order[1:]
        order = rest[box_iou(bs[best], bs[rest]) <= iou_threshold]
    return np.asarray(keep, dtype=np.intp)
