"""Text printed on objects, read off camera images and photographs (drug names on boxes, labels on bottles).

The reader is RapidOCR (Apache-2.0) running PP-OCR's text detection, orientation and recognition networks
(Apache-2.0, by the PaddleOCR authors) on onnxruntime, on the CPU. The networks ship inside the `rapidocr`
wheel from PyPI and are loaded from there by path: nothing is downloaded at run time, and a missing file is an
error saying so. Images are scaled so their short side is `[perception.text] detect_side_px` before the text
detector sees them (small print in a QVGA frame needs enlarging; a 12 MP photograph does not need all of its
pixels), and boxes come back in the input image's pixels.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from backend.config import TextReadingSettings
from backend.errors import TextReaderError
from backend.perception.detection import check_image
from backend.perception.text_match import MAX_TEXT_CHARS

log = logging.getLogger(__name__)

# The networks of the rapidocr wheel (its folder `models/`), by task.
RAPIDOCR_MODELS = {
    "Det": "PP-OCRv6_det_small.onnx",
    "Rec": "PP-OCRv6_rec_small.onnx",
    "Cls": "ch_ppocr_mobile_v2.0_cls_mobile.onnx",
}
MAX_READS = 200  # texts kept per image, best first: bounds what one image can make downstream work do


@dataclass(frozen=True)
class TextRead:
    text: str
    score: float  # the recogniser's confidence, in [0, 1]
    box_xyxy_px: tuple[float, float, float, float]  # the text's bounding box in input-image pixels

    @property
    def centre_px(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.box_xyxy_px
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))


class TextReader(Protocol):
    name: str

    def read(self, image_rgb: np.ndarray, short_side_px: int | None = None) -> list[TextRead]:
        """The texts in `image_rgb` ((H, W, 3) uint8 RGB), best first; the text detector sees the image scaled
        to `short_side_px` on its short side (None: the configured detect_side_px)."""
        ...


def rapidocr_model_paths() -> dict[str, Path]:
    """The bundled networks' files, or TextReaderError naming what is missing."""
    try:
        import rapidocr
    except ImportError as error:
        raise TextReaderError(
            "reading text needs the rapidocr package (pip install -e '.[ml]'), which carries its models"
        ) from error
    folder = Path(rapidocr.__file__).parent / "models"
    paths = {task: folder / name for task, name in RAPIDOCR_MODELS.items()}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise TextReaderError(f"the rapidocr package lacks its model files {missing}: reinstall rapidocr")
    return paths


class RapidOcrReader:
    """PP-OCR through RapidOCR; one image at a time (the engine is not thread-safe)."""

    name = "rapidocr"

    def __init__(self, settings: TextReadingSettings) -> None:
        from rapidocr import RapidOCR

        paths = rapidocr_model_paths()
        self._settings = settings
        self._lock = threading.Lock()
        threads = settings.threads
        self._engine = RapidOCR(
            params={
                "Global.log_level": "error",
                "Global.use_cls": settings.upside_down,
                "Global.text_score": settings.min_read_score,
                "Det.model_path": str(paths["Det"]),
                "Rec.model_path": str(paths["Rec"]),
                "Cls.model_path": str(paths["Cls"]),
                # The image arrives at detect_side_px already: no second scaling inside the engine.
                "Det.limit_type": "min",
                "Det.limit_side_len": 32,
                "EngineConfig.onnxruntime.intra_op_num_threads": threads,
                "EngineConfig.onnxruntime.inter_op_num_threads": 1,
            }
        )

    def read(self, image_rgb: np.ndarray, short_side_px: int | None = None) -> list[TextRead]:
        import cv2

        image = check_image(image_rgb)
        height, width = image.shape[:2]
        side = self._settings.detect_side_px if short_side_px is None else int(short_side_px)
        if not 32 <= side <= 4096:
            raise TextReaderError(f"a text detector's image side must be 32-4096 px, got {short_side_px}")
        scale = side / min(height, width)
        scale = min(scale, (self._settings.max_megapixels * 1e6 / (height * width)) ** 0.5)
        scaled = cv2.resize(image, (max(1, round(width * scale)), max(1, round(height * scale))))
        with self._lock:
            try:
                result = self._engine(cv2.cvtColor(scaled, cv2.COLOR_RGB2BGR))
            except Exception as error:  # the engine's own failures carry no type of ours
                raise TextReaderError(f"the text reader failed on a {width}x{height} image: {error}") from error
        texts, scores, boxes = result.txts or (), result.scores or (), result.boxes
        reads = []
        for text, score, polygon in zip(texts, scores, boxes if boxes is not None else (), strict=False):
            corners = np.asarray(polygon, dtype=float).reshape(-1, 2) / scale
            x0, y0 = np.clip(corners.min(axis=0), 0, (width, height))
            x1, y1 = np.clip(corners.max(axis=0), 0, (width, height))
            text = str(text).strip()[:MAX_TEXT_CHARS]
            if text and float(score) >= self._settings.min_read_score:
                reads.append(TextRead(text, round(float(score), 4), (float(x0), float(y0), float(x1), float(y1))))
        reads.sort(key=lambda r: -r.score)
        return reads[:MAX_READS]


def build_text_reader(settings: TextReadingSettings) -> TextReader | None:
    """The configured reader, or None when `[perception.text] reader` is "none"."""
    if settings.reader == "none":
        return None
    return RapidOcrReader(settings)
