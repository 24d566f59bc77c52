"""Images in and out through OpenCV: JPEG and PNG coding, image files, resizing, and marks drawn on images.

Images crossing these functions are RGB, (H, W, 3) uint8, or (H, W) grey where said: OpenCV's channel order
(BGR) stays inside this module. Drawing works in place on an RGB array, colours given as RGB.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np

from backend.errors import InvalidImageError

# A photograph of 40 MP is larger than any camera the product meets; a file that declares more pixels is
# refused before it is decoded (a few kilobytes of PNG can declare gigabytes). OpenCV reads the limit from
# the environment at its first decode, so it is set before cv2 is imported.
MAX_IMAGE_PIXELS = 40_000_000
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(MAX_IMAGE_PIXELS))

import cv2  # noqa: E402

MAX_IMAGE_FILE_BYTES = 64 * 1024 * 1024
JPEG_MAGIC = b"\xff\xd8"  # the first bytes of every JPEG file
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
BMP_MAGIC = b"BM"
# JPEG markers: the frame headers (SOF0-15 but DHT, JPG and DAC), which carry the size, and those without a length.
JPEG_FRAME_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
JPEG_BARE_MARKERS = frozenset(range(0xD0, 0xD8)) | {0x01}
JPEG_MAX_SEGMENTS = 1024  # before the frame header (real files have a few dozen): bounds the walk
JPEG_MAX_FILL_BYTES = 64

RGB = tuple[int, int, int]


def _as_uint8(image: np.ndarray) -> np.ndarray:
    """The image as a C-contiguous (H, W, 3) or (H, W) uint8 array, or InvalidImageError."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3) or image.size == 0:
        raise InvalidImageError(f"an image must be H x W x 3 RGB (or H x W grey), got shape {image.shape}")
    if image.dtype != np.uint8:
        if not np.issubdtype(image.dtype, np.number) or not np.all(np.isfinite(image)):
            raise InvalidImageError(f"an image must hold finite numbers, got dtype {image.dtype}")
        image = np.clip(np.rint(image), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(image)


def _to_cv(image: np.ndarray) -> np.ndarray:
    image = _as_uint8(image)
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)


def _encode(extension: str, image: np.ndarray, params: list[int]) -> bytes:
    ok, data = cv2.imencode(extension, _to_cv(image), params)
    if not ok:
        raise InvalidImageError(f"OpenCV could not encode a {image.shape} image as {extension}")
    return data.tobytes()


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of an RGB (or grey) image; other number types are rounded and clipped to 0..255."""
    return _encode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(min(max(quality, 1), 100))])


def encode_png(image: np.ndarray, compress_level: int = 6) -> bytes:
    """Lossless PNG bytes of an RGB (or grey) image."""
    return _encode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, int(min(max(compress_level, 0), 9))])


def _decode(data: bytes, flags: int) -> np.ndarray:
    """cv2.imdecode with the size limits; InvalidImageError if the bytes are not an image it decodes."""
    if len(data) > MAX_IMAGE_FILE_BYTES:
        raise InvalidImageError(f"an image file is at most {MAX_IMAGE_FILE_BYTES >> 20} MiB, got {len(data)} bytes")
    try:
        decoded = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as error:  # a header declaring more than the pixel limit, among others
        reason = str(error).strip().splitlines()[-1]
        raise InvalidImageError(
            f"the image does not decode ({reason}); at most {MAX_IMAGE_PIXELS / 1e6:.0f} MP is accepted"
        ) from None
    if decoded is None:
        raise InvalidImageError("the bytes are not an image OpenCV can decode (PNG, JPEG, BMP, TIFF...)")
    return decoded


def decode_image(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB from the bytes of a PNG, JPEG, BMP... file; InvalidImageError if they are not one,
    or declare more than MAX_IMAGE_PIXELS."""
    return np.ascontiguousarray(cv2.cvtColor(_decode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB))


def decode_grey_image(data: bytes) -> np.ndarray:
    """(H, W) uint8 grey from the bytes of an image file, decoded straight to grey (a third of the memory of
    RGB, and JPEG skips its colour conversion); errors as decode_image."""
    return np.ascontiguousarray(_decode(data, cv2.IMREAD_GRAYSCALE))


def declared_size_wh(file: BinaryIO) -> tuple[int, int]:
    """The (width, height) a PNG, JPEG or BMP file's header declares, read without decoding any pixel (a few
    kilobytes can declare gigapixels); InvalidImageError if the header is not one of these or is malformed."""
    head = file.read(26)
    if head.startswith(PNG_MAGIC):
        size = _png_size_wh(head)
    elif head.startswith(JPEG_MAGIC):
        file.seek(len(JPEG_MAGIC))
        size = _jpeg_size_wh(file)
    elif head.startswith(BMP_MAGIC):
        size = _bmp_size_wh(head)
    else:
        raise InvalidImageError("not a PNG, JPEG or BMP file")
    if min(size) <= 0:
        raise InvalidImageError(f"the header declares an image of {size[0]}x{size[1]} px")
    return size


def _png_size_wh(head: bytes) -> tuple[int, int]:
    """From the IHDR chunk, which the format puts first."""
    if len(head) < 24 or head[8:16] != b"\x00\x00\x00\x0dIHDR":
        raise InvalidImageError("a PNG file without its IHDR header")
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def _bmp_size_wh(head: bytes) -> tuple[int, int]:
    """From the DIB header: 16-bit sizes in the old OS/2 one (12 bytes), signed 32-bit (negative height:
    top-down rows) in the others."""
    if len(head) < 26:
        raise InvalidImageError("a BMP file cut short in its header")
    (dib_bytes,) = struct.unpack("<I", head[14:18])
    width, height = struct.unpack("<HH", head[18:22]) if dib_bytes == 12 else struct.unpack("<ii", head[18:26])
    return width, abs(height)


def _jpeg_size_wh(file: BinaryIO) -> tuple[int, int]:
    """From the first frame header (SOFn), walking the segments before it by their lengths."""
    for _ in range(JPEG_MAX_SEGMENTS):
        marker = _jpeg_marker(file)
        if marker in JPEG_BARE_MARKERS:
            continue
        if marker in (0xD8, 0xD9, 0xDA):  # a second start, the end or the scan before any frame header
            break
        length = _read_exactly(file, 2, "JPEG")
        (segment_bytes,) = struct.unpack(">H", length)
        if segment_bytes < 2:
            raise InvalidImageError("a JPEG file with a malformed segment length")
        if marker in JPEG_FRAME_MARKERS:
            _, height, width = struct.unpack(">BHH", _read_exactly(file, 5, "JPEG"))
            return width, height  # height 0 (given later, in a DNL segment) is refused by the caller
        file.seek(segment_bytes - 2, os.SEEK_CUR)
    raise InvalidImageError("a JPEG file without a frame header where it should be")


def _jpeg_marker(file: BinaryIO) -> int:
    """The next marker's code, past its 0xFF and any fill bytes."""
    if file.read(1) != b"\xff":
        raise InvalidImageError("a JPEG file whose segments do not follow one another")
    for _ in range(JPEG_MAX_FILL_BYTES):
        code = _read_exactly(file, 1, "JPEG")[0]
        if code != 0xFF:
            return code
    raise InvalidImageError("a JPEG file with a run of fill bytes")


def _read_exactly(file: BinaryIO, count: int, kind: str) -> bytes:
    data = file.read(count)
    if len(data) != count:
        raise InvalidImageError(f"a {kind} file cut short in its header")
    return data


def read_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an image file; InvalidImageError if it is no plain file, too large or not an
    image (a device or a pipe is never read: it may not end)."""
    path = Path(path)
    if not path.is_file():
        raise InvalidImageError(f"{path}: no such image file" if not path.exists() else f"{path}: not a plain file")
    with open(path, "rb") as file:
        data = file.read(MAX_IMAGE_FILE_BYTES + 1)
    if len(data) > MAX_IMAGE_FILE_BYTES:
        raise InvalidImageError(f"{path.name}: an image file is at most {MAX_IMAGE_FILE_BYTES >> 20} MiB")
    try:
        return decode_image(data)
    except InvalidImageError as error:
        raise InvalidImageError(f"{path.name}: {error}") from None


def resize(image: np.ndarray, size_wh_px: tuple[int, int], cubic: bool = False) -> np.ndarray:
    """The image at (width, height): area-averaged where it shrinks (no aliasing), bilinear or bicubic
    where it grows."""
    width, height = int(size_wh_px[0]), int(size_wh_px[1])
    if width < 1 or height < 1:
        raise InvalidImageError(f"cannot resize to {width}x{height} px")
    shrinks = width <= image.shape[1] and height <= image.shape[0]
    method = cv2.INTER_AREA if shrinks else (cv2.INTER_CUBIC if cubic else cv2.INTER_LINEAR)
    return cv2.resize(np.ascontiguousarray(image), (width, height), interpolation=method)


def blank(width_px: int, height_px: int, colour: RGB = (255, 255, 255)) -> np.ndarray:
    """An RGB canvas of one colour."""
    return np.full((int(height_px), int(width_px), 3), colour, dtype=np.uint8)


def _xy(point: Sequence[float]) -> tuple[int, int]:
    return int(round(float(point[0]))), int(round(float(point[1])))


def draw_box(image: np.ndarray, box_xyxy: Sequence[float], colour: RGB, thickness_px: int = 1) -> None:
    """A rectangle's outline (thickness_px > 0) or the filled rectangle (thickness_px < 0)."""
    cv2.rectangle(image, _xy(box_xyxy[:2]), _xy(box_xyxy[2:4]), colour, int(thickness_px))


def draw_line(image: np.ndarray, points: Sequence[Sequence[float]], colour: RGB, thickness_px: int = 1) -> None:
    """A polyline through the points."""
    pts = np.array([_xy(p) for p in points], dtype=np.int32).reshape(-1, 1, 2)
    cv2.polylines(image, [pts], False, colour, int(thickness_px), cv2.LINE_AA)


TEXT_HEIGHT_PX = 10  # of a capital at scale 1 below: the size of a small caption


def draw_text(image: np.ndarray, top_left: Sequence[float], text: str, colour: RGB, scale: float = 1.0) -> None:
    """One line of text whose top-left corner is at `top_left` (OpenCV's fonts draw ASCII only: other
    characters are shown as '?')."""
    ascii_text = text.encode("ascii", "replace").decode("ascii")
    font_scale = 0.35 * scale
    (_, height), _ = cv2.getTextSize(ascii_text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
    x, y = _xy(top_left)
    cv2.putText(image, ascii_text, (x, y + height), cv2.FONT_HERSHEY_SIMPLEX, font_scale, colour, 1, cv2.LINE_AA)


def draw_dot(image: np.ndarray, centre: Sequence[float], radius_px: int, colour: RGB) -> None:
    """A filled disc."""
    cv2.circle(image, _xy(centre), int(radius_px), colour, -1, cv2.LINE_AA)


def write_png(path: Path, image: np.ndarray) -> Path:
    """The image as a PNG file (its folder made if missing)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_png(image))
    return path
