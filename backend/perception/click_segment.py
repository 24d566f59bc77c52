"""The object under an operator's click, cut out of the image with no class: GrabCut seeded by the click.

The click is on the object, so a small disc round it is certainly object and the middle of a window round it
probably is; the rest of the window probably is not, and everything outside it certainly not. GrabCut's colour
models, learnt from those, then decide each pixel. The window is about what an object Pepper can hold covers:
on the robot, sized from the support plane's geometry (`plane_window`), for a photograph a share of the image.
The object is the connected part of the cut that holds the click.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.config import ClickSegmentSettings
from backend.errors import GeometryError, TargetRejected
from backend.geometry.rays import intersect_plane
from backend.perception.detection import check_image


@dataclass(frozen=True)
class Segment:
    """The clicked object: its pixels, their box, and the window it was cut in."""

    box_xyxy_px: tuple[float, float, float, float]
    mask: np.ndarray  # (H, W) bool, True on the object
    window_xyxy_px: tuple[int, int, int, int]  # where the cut was made

    @property
    def area_px(self) -> int:
        return int(self.mask.sum())


def default_window(click_px: Sequence[float], image_shape: tuple[int, ...], share: float) -> tuple[int, int, int, int]:
    """A square of `share` of the image's short side round the click, clipped to the image."""
    height, width = image_shape[:2]
    half = 0.5 * share * min(height, width)
    u, v = (float(c) for c in click_px)
    return _clipped((u - half, v - half, u + half, v + half), width, height)


def plane_window(frame, click_px: Sequence[float], support_height_m: float, settings: ClickSegmentSettings):
    """(window, widest object in pixels) for a click in `frame` (a CameraFrame): a square round the click as wide
    as `window_side_m` is where the click's ray meets the support plane, and how wide `object_max_width_m`
    shows there (the object stands there or nearer, so it shows at least that large); None when the ray does
    not meet the plane ahead."""
    try:
        _, range_m = intersect_plane(frame.ray_base(click_px), (0.0, 0.0, support_height_m), (0.0, 0.0, 1.0))
    except GeometryError:
        return None
    px_per_m = frame.intrinsics.fy_px / range_m
    side_px = settings.window_side_m * px_per_m
    u, v = (float(c) for c in click_px)
    height, width = frame.image_rgb.shape[:2]
    window = _clipped((u - side_px / 2, v - side_px / 2, u + side_px / 2, v + side_px / 2), width, height)
    return window, settings.object_max_width_m * px_per_m


def _clipped(box, width: int, height: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    return (
        max(0, int(np.floor(x0))),
        max(0, int(np.floor(y0))),
        min(width, int(np.ceil(x1))),
        min(height, int(np.ceil(y1))),
    )


def _shrunk(window, click: tuple[int, int], factor: float, width: int, height: int) -> tuple[int, int, int, int]:
    """The window `factor` as large round the click (never smaller than a few pixels), clipped to the image."""
    x0, y0, x1, y1 = window
    half_w, half_h = max(4.0, factor * (x1 - x0) / 2), max(4.0, factor * (y1 - y0) / 2)
    u, v = click
    return _clipped((u - half_w, v - half_h, u + half_w, v + half_h), width, height)


def _cut(image: np.ndarray, click: tuple[int, int], window, settings: ClickSegmentSettings) -> np.ndarray:
    import cv2

    x0, y0, x1, y1 = window
    mask = np.full(image.shape[:2], cv2.GC_BGD, np.uint8)
    mask[y0:y1, x0:x1] = cv2.GC_PR_BGD
    # Round the click, probably object; towards the window's edges, probably not.
    hw, hh = settings.core_share * (x1 - x0) / 2, settings.core_share * (y1 - y0) / 2
    u, v = click
    mask[max(y0, int(v - hh)) : min(y1, int(v + hh) + 1), max(x0, int(u - hw)) : min(x1, int(u + hw) + 1)] = (
        cv2.GC_PR_FGD
    )
    cv2.circle(mask, click, settings.seed_radius_px, int(cv2.GC_FGD), -1)
    background, foreground = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    bgr = np.ascontiguousarray(image[:, :, ::-1])
    try:
        cv2.grabCut(bgr, mask, None, background, foreground, settings.iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error as error:  # a window with no background left to learn from
        raise TargetRejected(f"the object under the click could not be cut out: {error.msg}") from None
    object_pixels = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    _, labels = cv2.connectedComponents(object_pixels, connectivity=4)
    return labels == labels[click[1], click[0]]


def segment_at(
    image_rgb: np.ndarray,
    click_px: Sequence[float],
    settings: ClickSegmentSettings,
    window_xyxy_px: Sequence[float] | None = None,
    max_width_px: float | None = None,
) -> Segment:
    """The object under `click_px` (u, v), or TargetRejected when the click is off the image or nothing is cut.

    `window_xyxy_px`: where the object can be at most (default: `default_window_share` of the image round the
    click). `max_width_px`: the widest a holdable object can show (from the support plane's geometry); a cut
    wider than that has taken in its surroundings, and is made again in a window `shrink_factor` as large, at
    most `max_shrinks` times."""
    image = check_image(image_rgb)
    height, width = image.shape[:2]
    u, v = (float(c) for c in click_px)
    if not (np.isfinite(u) and np.isfinite(v) and 0 <= u < width and 0 <= v < height):
        raise TargetRejected(f"the click ({u}, {v}) is outside the {width}x{height} image")
    click = (int(u), int(v))
    window = (
        _clipped(window_xyxy_px, width, height)
        if window_xyxy_px is not None
        else default_window(click, image.shape, settings.default_window_share)
    )
    if not (window[0] <= click[0] < window[2] and window[1] <= click[1] < window[3]):
        raise TargetRejected(f"the click {click} lies outside the window {window} it is cut in")
    pixels = _cut(image, click, window, settings)
    for _ in range(settings.max_shrinks if max_width_px is not None else 0):
        cols = np.nonzero(pixels.any(axis=0))[0]
        if cols.max() + 1 - cols.min() <= max_width_px:
            break
        window = _shrunk(window, click, settings.shrink_factor, width, height)
        pixels = _cut(image, click, window, settings)
    rows, cols = np.nonzero(pixels)
    if pixels.sum() < settings.min_area_px:
        raise TargetRejected(f"nothing stands out under the click at {click}: {int(pixels.sum())} px cut")
    box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
    return Segment(box, pixels, window)
