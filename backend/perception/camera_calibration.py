"""Camera intrinsics and lens distortion from views of a chessboard, with OpenCV (Zhang's method).

A board of `columns x rows` inner corners, `square_m` apart, is found in each image
(cv2.findChessboardCornersSB, which is sub-pixel accurate itself); `cv2.calibrateCamera` fits K and the
five distortion coefficients to all the views where it was found. The views where it was not, or too few
corners, are skipped with the reason.

Images are taken one at a time and only their corners and size kept, so a folder of photographs costs the
memory of one. An image larger than the search size is searched shrunk (the search's time and memory grow
with the pixels) and its corners refined at full size with cv2.cornerSubPix.
"""

from __future__ import annotations

import io
import math
import re
import time
from collections.abc import Iterable, Iterator, MutableMapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np
import tomlkit

from backend.config import CameraCalibrationSettings, Settings
from backend.errors import CalibrationError, InvalidImageError
from backend.geometry.camera import PinholeCamera
from backend.geometry.camera_file import CameraCalibration
from backend.perception.calibration import rewrite_settings
from backend.util.images import declared_size_wh, decode_grey_image

MIN_VIEWS = 6  # fewer views leave the focal length and the distortion entangled
MAX_BOARD_CORNERS = 30  # per side: bounds the input, far above any printable board
DEFAULT_LIMITS = CameraCalibrationSettings()  # [camera_calibration]'s defaults
SEARCH_MAX_MEGAPIXELS = DEFAULT_LIMITS.search_max_megapixels
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
SUBPIX_MAX_HALF_WINDOW_PX = 32  # bounds cornerSubPix's work on a huge image; the search's error is far smaller


@dataclass(frozen=True)
class Board:
    columns: int  # inner corners along a row
    rows: int
    square_m: float

    @classmethod
    def parse(cls, text: str, square_m: float) -> Board:
        """ "9x6" (inner corners) and the square's side in metres."""
        match = re.fullmatch(r"\s*(\d{1,2})\s*[xX]\s*(\d{1,2})\s*", text)
        if match is None:
            raise CalibrationError(f"board must be COLUMNSxROWS inner corners, e.g. 9x6, got {text!r}")
        columns, rows = int(match[1]), int(match[2])
        if not (3 <= columns <= MAX_BOARD_CORNERS and 3 <= rows <= MAX_BOARD_CORNERS) or columns == rows:
            raise CalibrationError(
                f"board {columns}x{rows}: 3 to {MAX_BOARD_CORNERS} inner corners per side, and a different "
                "count on each (a square board's orientation is ambiguous)"
            )
        if not (0.005 <= square_m <= 0.5):
            raise CalibrationError(f"square size must be within [0.005, 0.5] m, got {square_m}")
        return cls(columns, rows, square_m)

    def object_points(self) -> np.ndarray:
        """The inner corners on the board's plane (z = 0), row by row, in metres."""
        grid = np.mgrid[0 : self.columns, 0 : self.rows].T.reshape(-1, 2)
        points = np.zeros((len(grid), 3), np.float32)
        points[:, :2] = grid * self.square_m
        return points


@dataclass
class CalibrationReport:
    camera: PinholeCamera
    rms_px: float
    view_errors_px: list[float]  # per view used, its own reprojection RMS
    views_used: list[int]  # indices into the images given
    views_skipped: list[tuple[int, str]] = field(default_factory=list)

    def as_calibration(self) -> CameraCalibration:
        return CameraCalibration(self.camera, self.rms_px, len(self.views_used), time.time())

    def figures(self) -> dict:
        c = self.camera
        return {
            "width_px": c.width_px,
            "height_px": c.height_px,
            "fx_px": round(c.fx_px, 3),
            "fy_px": round(c.fy_px, 3),
            "cx_px": round(c.cx_px, 3),
            "cy_px": round(c.cy_px, 3),
            "distortion": [round(v, 5) for v in c.distortion],
            "rms_px": round(self.rms_px, 4),
            "view_errors_px": [round(v, 4) for v in self.view_errors_px],
            "views_used": len(self.views_used),
            "views_skipped": [{"view": i, "reason": why} for i, why in self.views_skipped],
        }


@dataclass(frozen=True)
class BoardView:
    """What calibration keeps of one image: its size and the board's corners in it (None: not searched or not
    found)."""

    size_wh: tuple[int, int]
    corners: np.ndarray | None


def _grey(image: np.ndarray) -> np.ndarray:
    if image.dtype != np.uint8 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise CalibrationError(f"images must be H x W x 3 uint8 RGB or H x W grey, got {image.dtype} {image.shape}")
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def _search(gray: np.ndarray, board: Board) -> np.ndarray | None:
    found, corners = cv2.findChessboardCornersSB(
        gray, (board.columns, board.rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
    )
    return corners.astype(np.float32) if found else None


def find_board(
    image: np.ndarray, board: Board, search_max_megapixels: float = SEARCH_MAX_MEGAPIXELS
) -> np.ndarray | None:
    """The board's inner corners (N, 1, 2) in pixels, in `object_points` order, or None. An image (RGB or grey)
    of more than search_max_megapixels is searched shrunk to that size, the corners refined at full size."""
    gray = _grey(image)
    height, width = gray.shape
    scale = math.sqrt(search_max_megapixels * 1e6 / (height * width))
    if scale >= 1.0:
        return _search(gray, board)
    small_wh = (max(1, round(width * scale)), max(1, round(height * scale)))
    corners = _search(cv2.resize(gray, small_wh, interpolation=cv2.INTER_AREA), board)
    if corners is None:
        return None
    ratio = np.array([width / small_wh[0], height / small_wh[1]], np.float32)
    return _refined(gray, (corners + 0.5) * ratio - 0.5, board)  # pixel centres: shrunk to full size


def _refined(gray: np.ndarray, corners: np.ndarray, board: Board) -> np.ndarray:
    """Corners placed to within a few pixels, refined with cv2.cornerSubPix in a window that stays inside the
    squares around each (under half the corner spacing); one that wanders out of its window keeps its place."""
    grid = corners.reshape(board.rows, board.columns, 2)
    spacing_px = min(
        float(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min()),
        float(np.linalg.norm(np.diff(grid, axis=1), axis=-1).min()),
    )
    half_px = int(np.clip(0.4 * spacing_px, 2, SUBPIX_MAX_HALF_WINDOW_PX))
    refined = cv2.cornerSubPix(gray, corners.copy(), (half_px, half_px), (-1, -1), SUBPIX_CRITERIA)
    moved_px = np.abs(refined - corners).max(axis=-1, keepdims=True)
    return np.where(moved_px <= half_px, refined, corners).astype(np.float32)


def board_views(
    images: Iterable[np.ndarray], board: Board, search_max_megapixels: float = SEARCH_MAX_MEGAPIXELS
) -> list[BoardView]:
    """Each image's size and board corners, the images taken one at a time (a generator may decode each in
    turn). An image of another size than the first is not searched: calibration skips it."""
    views: list[BoardView] = []
    for image in images:
        size_wh = (int(image.shape[1]), int(image.shape[0]))
        searched = not views or size_wh == views[0].size_wh
        views.append(BoardView(size_wh, find_board(image, board, search_max_megapixels) if searched else None))
        del image  # its pixels go before the next image is decoded
    return views


def calibrate(
    images: Iterable[np.ndarray], board: Board, search_max_megapixels: float = SEARCH_MAX_MEGAPIXELS
) -> CalibrationReport:
    """K and distortion from every image the board is found in (all of the first one's size)."""
    return calibrate_views(board_views(images, board, search_max_megapixels), board)


def calibrate_views(views: list[BoardView], board: Board) -> CalibrationReport:
    """K and distortion from the views' corners (those of the first view's size)."""
    if not views:
        raise CalibrationError("no images to calibrate from")
    width, height = views[0].size_wh
    object_points, image_points, used, skipped = [], [], [], []
    for index, view in enumerate(views):
        if view.size_wh != (width, height):
            skipped.append((index, f"size {view.size_wh[0]}x{view.size_wh[1]}, not {width}x{height}"))
        elif view.corners is None:
            skipped.append((index, f"no {board.columns}x{board.rows} board found"))
        else:
            object_points.append(board.object_points())
            image_points.append(view.corners)
            used.append(index)
    if len(used) < MIN_VIEWS:
        raise CalibrationError(
            f"the board was found in {len(used)} of {len(views)} views; at least {MIN_VIEWS} are needed "
            "(hold it at several angles, filling different parts of the image)"
        )
    rms, K, distortion, rotations, translations = cv2.calibrateCamera(
        object_points, image_points, (width, height), None, None
    )
    errors = []
    for points, corners, r, t in zip(object_points, image_points, rotations, translations, strict=True):
        projected, _ = cv2.projectPoints(points, r, t, K, distortion)
        errors.append(float(np.sqrt(np.mean(np.sum((projected - corners) ** 2, axis=-1)))))
    camera = PinholeCamera.from_calibration(width, height, K, np.ravel(distortion)[:5])
    return CalibrationReport(camera, float(rms), errors, used, skipped)


def write_camera_file_setting(config_file: str | Path, camera_file: str | Path) -> Settings:
    """Point `[robot] camera_file` in the TOML settings at this robot's camera file."""
    target = str(Path(camera_file).resolve())

    def edit(document) -> None:
        robot = document.get("robot")
        if robot is None:
            document.add("robot", tomlkit.table())
            robot = document["robot"]
        if not isinstance(robot, MutableMapping):
            raise CalibrationError(f"{config_file}: robot is not a table")
        robot["camera_file"] = target

    return rewrite_settings(config_file, edit)


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
MAX_IMAGES = 200
MAX_IMAGE_BYTES = 20 * 1024 * 1024


@dataclass(frozen=True)
class _ImageFile:
    path: Path  # resolved, inside the folder
    size_wh: tuple[int, int]  # as its header declares


def read_board_images(folder: str | Path, limits: CameraCalibrationSettings = DEFAULT_LIMITS) -> Iterator[np.ndarray]:
    """The photographs in a folder (png, jpg, bmp), sorted by name, decoded to grey one at a time as the iterator
    is advanced. Every file is checked from its header before any is decoded: only plain files that lie inside
    the folder count (a link pointing out of it is refused), each within the per-image limit, all within the
    run's budget. A file that does not decode is an error naming it."""
    return map(_decoded, _checked_image_files(Path(folder), limits))


def _checked_image_files(folder: Path, limits: CameraCalibrationSettings) -> list[_ImageFile]:
    root = folder.resolve()
    if not root.is_dir():
        raise CalibrationError(f"{folder}: no such folder")
    files: list[_ImageFile] = []
    total_px = 0
    for path in sorted(p for p in root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        if len(files) == MAX_IMAGES:
            raise CalibrationError(f"{root}: more than {MAX_IMAGES} images")
        checked = _checked_image_file(root, path, limits)
        total_px += checked.size_wh[0] * checked.size_wh[1]
        if total_px > limits.max_total_megapixels * 1e6:
            raise CalibrationError(
                f"{path.name}: the images up to it hold {total_px / 1e6:.1f} MP, over the "
                f"{limits.max_total_megapixels:g} MP one calibration reads ([camera_calibration] "
                "max_total_megapixels): use fewer or smaller images"
            )
        files.append(checked)
    if not files:
        raise CalibrationError(f"{root}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _checked_image_file(root: Path, path: Path, limits: CameraCalibrationSettings) -> _ImageFile:
    real = path.resolve()
    if real.parent != root or not real.is_file():
        raise CalibrationError(f"{path.name}: not a plain file inside {root}")
    if real.stat().st_size > MAX_IMAGE_BYTES:
        raise CalibrationError(f"{path.name}: larger than {MAX_IMAGE_BYTES // (1024 * 1024)} MB")
    with open(real, "rb") as file:
        width, height = _declared_size_wh(path.name, file)
    if width * height > limits.max_image_megapixels * 1e6:
        raise CalibrationError(
            f"{path.name}: {width}x{height} px ({width * height / 1e6:.1f} MP), over the "
            f"{limits.max_image_megapixels:g} MP a calibration image may have ([camera_calibration] "
            "max_image_megapixels)"
        )
    return _ImageFile(real, (width, height))


def _declared_size_wh(name: str, file: BinaryIO) -> tuple[int, int]:
    try:
        return declared_size_wh(file)
    except InvalidImageError as error:
        raise CalibrationError(f"{name}: {error}") from None


def _decoded(image_file: _ImageFile) -> np.ndarray:
    """The file decoded to grey, if it still is the image whose header was checked."""
    name = image_file.path.name
    with open(image_file.path, "rb") as file:
        data = file.read(MAX_IMAGE_BYTES + 1)
    if len(data) > MAX_IMAGE_BYTES or _declared_size_wh(name, io.BytesIO(data)) != image_file.size_wh:
        raise CalibrationError(f"{name}: changed while the folder was being read")
    try:
        image = decode_grey_image(data)
    except InvalidImageError as error:
        raise CalibrationError(f"{name}: {error}") from None
    if sorted(image.shape) != sorted(image_file.size_wh):  # sorted: EXIF orientation may turn the image
        raise CalibrationError(f"{name}: decodes to {image.shape[1]}x{image.shape[0]} px, not as its header says")
    return image
