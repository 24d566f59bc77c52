"""The embedded default detector: MediaPipe Objectron's 2D SSD-MobileNetV2 (OpenImages v4, 24 classes).

The TFLite graph stops before post-processing: it returns raw box encodings and per-class logits
(to pass through a sigmoid) for 1917 fixed SSD anchors, which `anchors` rebuilds and `decode` turns
into boxes.

Small, far objects are the weak spot of a 300x300 input, so `detect` can also look at a 2x2 grid
of overlapping tiles (each 60 % of the frame), which magnifies the image 1.67x. A box touching a
tile edge that lies inside the frame is probably cut by it and is dropped; the whole-frame pass or a
neighbouring tile sees that object whole. Everything is merged with per-label NMS.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from backend.errors import DetectorConfigError
from backend.perception.detection import Detection, check_image, nms
from backend.util.images import resize

MODEL_NAME = "ssd-oidv4"
INPUT_SIZE_PX = 300
FEATURE_STRIDES_PX = (16, 32, 64, 128, 256, 512)
MIN_ANCHOR_SCALE = 0.2  # anchor side as a fraction of the input side, lowest layer
MAX_ANCHOR_SCALE = 0.95  # highest layer
ASPECT_RATIOS = (1.0, 2.0, 0.5, 3.0, 0.3333)  # width / height
LOWEST_LAYER_ANCHORS = ((0.1, 1.0), (None, 2.0), (None, 0.5))  # (scale or None for the layer's scale, aspect)
ANCHOR_OFFSET = 0.5  # anchor centres sit in the middle of their feature-map cell
NUM_ANCHORS = 1917
BOX_CODER_SCALES = (10.0, 10.0, 5.0, 5.0)  # y, x, h, w
MAX_DEFAULT_THREADS = 4  # default CPU threads: the core count, capped here
TILE_FRACTION = 0.6  # each tile's side as a fraction of the frame's: neighbours overlap by 20 %
TILE_EDGE_MARGIN_FRACTION = 0.025  # of the tile side: a box this close to an inner tile edge counts as cut by it


@dataclass(frozen=True)
class AnchorLayer:
    grid_size: int  # cells per side of the square feature map
    anchor_shapes: tuple[tuple[float, float], ...]  # (scale, aspect ratio) of each anchor in a cell


def _layer_scale(layer: int, num_layers: int) -> float:
    return MIN_ANCHOR_SCALE + (MAX_ANCHOR_SCALE - MIN_ANCHOR_SCALE) * layer / (num_layers - 1)


def anchor_layers(input_size_px: int = INPUT_SIZE_PX) -> list[AnchorLayer]:
    """The six feature layers, lowest (finest) first, with their grid sizes and anchor shapes."""
    num_layers = len(FEATURE_STRIDES_PX)
    layers = []
    for layer, stride_px in enumerate(FEATURE_STRIDES_PX):
        scale = _layer_scale(layer, num_layers)
        if layer == 0:
            shapes = tuple((scale if s is None else s, aspect) for s, aspect in LOWEST_LAYER_ANCHORS)
        else:
            next_scale = 1.0 if layer == num_layers - 1 else _layer_scale(layer + 1, num_layers)
            shapes = tuple((scale, aspect) for aspect in ASPECT_RATIOS) + ((math.sqrt(scale * next_scale), 1.0),)
        layers.append(AnchorLayer(grid_size=math.ceil(input_size_px / stride_px), anchor_shapes=shapes))
    return layers


def anchors(input_size_px: int = INPUT_SIZE_PX) -> NDArray[np.float64]:
    """(1917, 4) anchors as (y_centre, x_centre, height, width), fractions of the input side.

    Ordered as the model's outputs: layer by layer, then row, column, and anchor within the cell.
    """
    rows = []
    for layer in anchor_layers(input_size_px):
        n = layer.grid_size
        centres = (np.arange(n) + ANCHOR_OFFSET) / n
        yc, xc = np.meshgrid(centres, centres, indexing="ij")
        sizes = np.array([(s / math.sqrt(a), s * math.sqrt(a)) for s, a in layer.anchor_shapes])  # (h, w)
        k = len(sizes)
        grid = np.empty((n, n, k, 4))
        grid[..., 0] = yc[..., None]
        grid[..., 1] = xc[..., None]
        grid[..., 2] = sizes[:, 0]
        grid[..., 3] = sizes[:, 1]
        rows.append(grid.reshape(-1, 4))
    return np.concatenate(rows)


def decode_boxes(box_encodings: np.ndarray, anchors_ycxchw: np.ndarray) -> NDArray[np.float64]:
    """Raw (N, 4) [ty, tx, th, tw] encodings -> (N, 4) boxes (x_min, y_min, x_max, y_max), input fractions."""
    enc = np.asarray(box_encodings, dtype=float).reshape(-1, 4)
    a = np.asarray(anchors_ycxchw, dtype=float).reshape(-1, 4)
    sy, sx, sh, sw = BOX_CODER_SCALES
    yc = enc[:, 0] / sy * a[:, 2] + a[:, 0]
    xc = enc[:, 1] / sx * a[:, 3] + a[:, 1]
    h = np.exp(enc[:, 2] / sh) * a[:, 2]
    w = np.exp(enc[:, 3] / sw) * a[:, 3]
    return np.stack([xc - 0.5 * w, yc - 0.5 * h, xc + 0.5 * w, yc + 0.5 * h], axis=-1)


def decode(
    box_encodings: np.ndarray, scores: np.ndarray, anchors_ycxchw: np.ndarray
) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.float64]]:
    """Raw outputs -> (boxes (N, 4) xyxy in input fractions, best class (N,), its score (N,)).

    `scores` is (N, C) with class 0 the background, which is never chosen.
    """
    sc = np.asarray(scores, dtype=float)
    sc = sc.reshape(-1, sc.shape[-1])
    boxes = decode_boxes(box_encodings, anchors_ycxchw)
    if len(boxes) != len(sc):
        raise ValueError(f"{len(boxes)} box encodings but {len(sc)} score rows")
    classes = np.argmax(sc[:, 1:], axis=1) + 1
    return boxes, classes.astype(np.intp), sc[np.arange(len(sc)), classes]


def sigmoid(logits: np.ndarray) -> NDArray[np.float64]:
    """Class logits -> independent per-class scores in [0, 1] (the model's outputs are pre-sigmoid)."""
    x = np.asarray(logits, dtype=float)
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # = 1 / (1 + exp(-x)), without overflow


def tile_windows(width_px: int, height_px: int, tiles: bool = True) -> list[tuple[int, int, int, int]]:
    """Crops (x0, y0, x1, y1) to run: the whole frame, then the 2x2 overlapping tiles."""
    windows = [(0, 0, width_px, height_px)]
    if tiles:
        tw, th = round(TILE_FRACTION * width_px), round(TILE_FRACTION * height_px)
        for y0 in (0, height_px - th):
            for x0 in (0, width_px - tw):
                windows.append((x0, y0, x0 + tw, y0 + th))
    return windows


def preprocess(image_rgb: np.ndarray) -> NDArray[np.float32]:
    """(H, W, 3) uint8 -> (300, 300, 3) float32 in [-1, 1], stretched (no letterbox) as the model was trained."""
    resized = resize(image_rgb, (INPUT_SIZE_PX, INPUT_SIZE_PX))
    return resized.astype(np.float32) * (2.0 / 255.0) - 1.0


def _load_interpreter(model_path: Path, num_threads: int):
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError as exc:
        raise ImportError("the SSD detector needs ai-edge-litert: pip install ai-edge-litert") from exc
    return Interpreter(model_path=str(model_path), num_threads=num_threads)


class SsdMobilenetDetector:
    """SSD-MobileNetV2 (OpenImages v4) through LiteRT; whole frame plus optional 2x2 tiles."""

    name = "ssd-oidv4"

    def __init__(
        self,
        model_path: str | Path | None = None,
        score_threshold: float = 0.3,
        iou_threshold: float = 0.5,
        tiles: bool = True,
        target_labels: Iterable[str] | None = None,
        labels: Sequence[str] | None = None,
        num_threads: int | None = None,
    ) -> None:
        from models.registry import ensure, load_label_map

        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.tiles = bool(tiles)
        self.model_path = Path(model_path) if model_path is not None else ensure(MODEL_NAME)
        self.labels = list(labels) if labels is not None else load_label_map(MODEL_NAME)
        threads = num_threads or min(os.cpu_count() or 1, MAX_DEFAULT_THREADS)
        self._interpreter = _load_interpreter(self.model_path, threads)
        self._input = self._interpreter.get_input_details()[0]
        outputs = {d["name"]: d for d in self._interpreter.get_output_details()}
        self._boxes_out = next(d for n, d in outputs.items() if "box" in n)
        self._scores_out = next(d for n, d in outputs.items() if "class" in n)
        self._anchors = anchors()
        num_boxes, num_classes = (int(v) for v in self._scores_out["shape"][-2:])
        if num_boxes != len(self._anchors) or tuple(self._boxes_out["shape"][-2:]) != (len(self._anchors), 4):
            raise DetectorConfigError(
                f"{self.model_path} is not the {MODEL_NAME} SSD graph: outputs "
                f"{list(self._boxes_out['shape'])} and {list(self._scores_out['shape'])}, "
                f"expected [1, {len(self._anchors)}, 4] and [1, {len(self._anchors)}, C]"
            )
        if len(self.labels) != num_classes:
            raise DetectorConfigError(f"{len(self.labels)} labels for a model with {num_classes} classes")
        self._class_mask = np.ones(num_classes, dtype=bool)
        self._class_mask[0] = False
        if target_labels is not None:
            wanted = set(target_labels)
            unknown = wanted - set(self.labels[1:])
            if unknown:
                raise DetectorConfigError(f"unknown labels {sorted(unknown)}; the model knows {self.labels[1:]}")
            self._class_mask = np.array([label in wanted for label in self.labels]) & self._class_mask
        self._interpreter.allocate_tensors()
        self._lock = threading.Lock()

    def raw_outputs(self, crops: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Run the network on each crop: (n, 1917, 4) box encodings and (n, 1917, 24) class logits.

        One crop per invocation: the graph has fixed-shape reshapes, so it cannot be batched.
        """
        inputs = [preprocess(c)[None] for c in crops]
        encodings, logits = [], []
        with self._lock:
            for x in inputs:
                self._interpreter.set_tensor(self._input["index"], x)
                self._interpreter.invoke()
                encodings.append(self._interpreter.get_tensor(self._boxes_out["index"])[0].copy())
                logits.append(self._interpreter.get_tensor(self._scores_out["index"])[0].copy())
        return np.stack(encodings), np.stack(logits)

    def detect(self, image_rgb: np.ndarray) -> list[Detection]:
        """Detections above the score threshold in full-image pixels, best first."""
        image = check_image(image_rgb)
        height, width = image.shape[:2]
        windows = tile_windows(width, height, self.tiles)
        encodings, logits = self.raw_outputs([image[y0:y1, x0:x1] for x0, y0, x1, y1 in windows])
        scores = np.where(self._class_mask, sigmoid(logits), 0.0)

        all_boxes, all_classes, all_scores = [], [], []
        for (x0, y0, x1, y1), enc, sc in zip(windows, encodings, scores, strict=True):
            boxes, classes, best = decode(enc, sc, self._anchors)
            keep = best >= self.score_threshold
            boxes, classes, best = boxes[keep], classes[keep], best[keep]
            boxes = boxes * [x1 - x0, y1 - y0, x1 - x0, y1 - y0] + [x0, y0, x0, y0]
            if (x1 - x0, y1 - y0) != (width, height):
                boxes, classes, best = _drop_cut_boxes(boxes, classes, best, (x0, y0, x1, y1), width, height)
            boxes = np.clip(boxes, [x0, y0, x0, y0], [x1, y1, x1, y1])
            all_boxes.append(boxes)
            all_classes.append(classes)
            all_scores.append(best)
        boxes = np.concatenate(all_boxes)
        classes = np.concatenate(all_classes)
        best = np.concatenate(all_scores)

        detections = []
        for cls in np.unique(classes):
            idx = np.flatnonzero(classes == cls)
            for i in idx[nms(boxes[idx], best[idx], self.iou_threshold)]:
                box = tuple(float(v) for v in boxes[i])
                detections.append(Detection(label=self.labels[cls], score=float(best[i]), box_xyxy_px=box))
        detections.sort(key=lambda d: d.score, reverse=True)
        return detections


def _drop_cut_boxes(
    boxes: np.ndarray,
    classes: np.ndarray,
    scores: np.ndarray,
    window: tuple[int, int, int, int],
    width_px: int,
    height_px: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop boxes (full-image pixels) reaching a tile edge that is not also an edge of the image."""
    x0, y0, x1, y1 = window
    mx, my = TILE_EDGE_MARGIN_FRACTION * (x1 - x0), TILE_EDGE_MARGIN_FRACTION * (y1 - y0)
    cut = np.zeros(len(boxes), dtype=bool)
    if x0 > 0:
        cut |= boxes[:, 0] <= x0 + mx
    if y0 > 0:
        cut |= boxes[:, 1] <= y0 + my
    if x1 < width_px:
        cut |= boxes[:, 2] >= x1 - mx
    if y1 < height_px:
        cut |= boxes[:, 3] >= y1 - my
    return boxes[~cut], classes[~cut], scores[~cut]
