"""Camera intrinsics and lens distortion from views of a chessboard, with OpenCV (Zhang's method).

A board of `columns x rows` inner corners, `square_m` apart, is found in each image
(cv2.findChessboardCornersSB, which is sub-pixel accurate itself); `cv2.calibrateCamera` fits K and the
five distortion coefficients to all the views where it was found. The views where it was not, or too few
corners, are skipped with the reason.
"""

from __future__ import annotations

import re
import time
from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import tomlkit

from backend.config import Settings
from backend.errors import CalibrationError, InvalidImageError
from backend.geometry.camera import PinholeCamera
from backend.geometry.camera_file import CameraCalibration
from backend.perception.calibration import rewrite_settings
from backend.util.images import read_image

MIN_VIEWS = 6  # fewer views leave the focal length and the distortion entangled
MAX_BOARD_CORNERS = 30  # per side: bounds the input, far above any printable board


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


def find_board(image_rgb: np.ndarray, board: Board) -> np.ndarray | None:
    """The board's inner corners (N, 1, 2) in pixels, in `object_points` order, or None."""
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.dtype != np.uint8:
        raise CalibrationError(f"images must be H x W x 3 uint8 RGB, got {image_rgb.dtype} {image_rgb.shape}")
    gray = cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY)
    found, corners = cv2.findChessboardCornersSB(
        gray, (board.columns, board.rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
    )
    return corners.astype(np.float32) if found else None


def calibrate(images: Sequence[np.ndarray], board: Board) -> CalibrationReport:
    """K and distortion from every image the board is found in (all of one size)."""
    if not images:
        raise CalibrationError("no images to calibrate from")
    height, width = images[0].shape[:2]
    object_points, image_points, used, skipped = [], [], [], []
    for index, image in enumerate(images):
        if image.shape[:2] != (height, width):
            skipped.append((index, f"size {image.shape[1]}x{image.shape[0]}, not {width}x{height}"))
            continue
        corners = find_board(image, board)
        if corners is None:
            skipped.append((index, f"no {board.columns}x{board.rows} board found"))
            continue
        object_points.append(board.object_points())
        image_points.append(corners)
        used.append(index)
    if len(used) < MIN_VIEWS:
        raise CalibrationError(
            f"the board was found in {len(used)} of {len(images)} views; at least {MIN_VIEWS} are needed "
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


def read_board_images(folder: str | Path) -> list[np.ndarray]:
    """The photographs in a folder (png, jpg, bmp), sorted by name, decoded to RGB. Only plain files that lie
    inside the folder count (a link pointing out of it is refused); an undecodable one is an error naming it."""
    root = Path(folder).resolve()
    if not root.is_dir():
        raise CalibrationError(f"{folder}: no such folder")
    images = []
    for path in sorted(p for p in root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        real = path.resolve()
        if real.parent != root or not real.is_file():
            raise CalibrationError(f"{path.name}: not a plain file inside {root}")
        if real.stat().st_size > MAX_IMAGE_BYTES:
            raise CalibrationError(f"{path.name}: larger than {MAX_IMAGE_BYTES // (1024 * 1024)} MB")
        if len(images) == MAX_IMAGES:
            raise CalibrationError(f"{root}: more than {MAX_IMAGES} images")
        try:
            images.append(read_image(real))
        except InvalidImageError as error:
            raise CalibrationError(f"{path.name}: {error}") from None
    if not images:
        raise CalibrationError(f"{root}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return images
