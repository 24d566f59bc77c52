"""Real printed text on simulated objects: words drawn into a texture with OpenCV's vector (Hershey) fonts.

A label the text reader is measured on has to be text, not strokes that look like it from afar, so the
words are drawn glyph by glyph, anti-aliased, fitted to the space the print has on the object. Faces of
a box are drawn on a canvas of the face's own aspect and then stretched into their atlas cell, so that
letters come out with their true proportions on the object.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType

import cv2
import numpy as np

# The faces of printed packaging, in OpenCV's Hershey families: plain and bold sans, plain and bold serif.
PRINT_FONTS: Mapping[str, int] = MappingProxyType(
    {
        "sans": cv2.FONT_HERSHEY_SIMPLEX,
        "sans-bold": cv2.FONT_HERSHEY_DUPLEX,
        "serif": cv2.FONT_HERSHEY_COMPLEX,
        "serif-bold": cv2.FONT_HERSHEY_TRIPLEX,
    }
)
_BOLD_STROKE_PER_SCALE = {"sans": 1.6, "sans-bold": 2.4, "serif": 1.6, "serif-bold": 2.6}
MAX_PRINT_CHARS = 40


def _checked_text(text: str) -> str:
    if not isinstance(text, str) or not text.strip():
        raise ValueError("printed text must be a non-empty string")
    if len(text) > MAX_PRINT_CHARS:
        raise ValueError(f"printed text is {len(text)} characters long; at most {MAX_PRINT_CHARS} fit on a label")
    if not text.isascii() or not text.isprintable():
        # The Hershey fonts draw printable ASCII only; anything else would come out as '?'.
        raise ValueError(f"printed text {text!r} must be printable ASCII")
    return text


def font_of(name: str) -> int:
    try:
        return PRINT_FONTS[name]
    except KeyError:
        raise ValueError(f"unknown print font {name!r}; fonts: {', '.join(PRINT_FONTS)}") from None


def print_line(
    canvas: np.ndarray,
    text: str,
    box_xyxy_px: Sequence[float],
    ink_rgb: Sequence[float],
    font: str = "sans",
) -> tuple[int, int, int, int]:
    """Draw one line of `text` as large as fits in the box, centred in it; return the inked box (x0, y0, x1, y1).

    `canvas` is a float or uint8 RGB image and is drawn on in place. The text keeps its proportions: it is
    scaled to the box's width or height, whichever binds first.
    """
    text = _checked_text(text)
    face = font_of(font)
    x0, y0, x1, y1 = (float(v) for v in box_xyxy_px)
    if not (x1 - x0 >= 4 and y1 - y0 >= 4):
        raise ValueError(f"a print box must be at least 4 px on each side, got {list(box_xyxy_px)}")
    # Measure at scale 1 with the stroke it will have, then scale to fit (stroke grows with the scale).
    (w1, h1), base1 = cv2.getTextSize(text, face, 1.0, 2)
    scale = min((x1 - x0) / w1, (y1 - y0) / (h1 + base1))
    thickness = max(1, int(round(_BOLD_STROKE_PER_SCALE[font] * scale)))
    (w, h), base = cv2.getTextSize(text, face, scale, thickness)
    left = int(round(x0 + (x1 - x0 - w) / 2))
    baseline = int(round(y0 + (y1 - y0 + h - base) / 2))
    colour = tuple(float(c) for c in ink_rgb)
    cv2.putText(canvas, text, (left, baseline), face, scale, colour, thickness, cv2.LINE_AA)
    return left, baseline - h, left + w, baseline + base


def stretched_into(cell_shape: tuple[int, int], canvas: np.ndarray) -> np.ndarray:
    """A face's canvas resized to its atlas cell (rows, columns): the mesh stretches it back on the object."""
    rows, cols = cell_shape
    return cv2.resize(canvas, (cols, rows), interpolation=cv2.INTER_AREA)


def face_canvas(size_px_along_width: int, width_m: float, height_m: float, rgb: Sequence[float]) -> np.ndarray:
    """A blank float canvas with the face's true aspect: `size_px_along_width` columns for `width_m`."""
    if not (width_m > 0 and height_m > 0):
        raise ValueError(f"a face must have a positive size, got {width_m} x {height_m} m")
    rows = max(8, int(round(size_px_along_width * height_m / width_m)))
    canvas = np.empty((rows, int(size_px_along_width), 3), np.float32)
    canvas[:] = np.asarray(rgb, np.float32)
    return canvas
