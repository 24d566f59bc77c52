"""Images in and out through OpenCV: colours stay in RGB order, coding is faithful, bad files are refused."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from backend.errors import InvalidImageError
from backend.util.images import (
    JPEG_MAGIC,
    MAX_IMAGE_PIXELS,
    blank,
    decode_image,
    draw_box,
    draw_text,
    encode_jpeg,
    encode_png,
    read_image,
    resize,
    write_png,
)


def _scene() -> np.ndarray:
    """A red left half, a blue right half, a green square: any channel swap shows."""
    image = np.zeros((48, 64, 3), np.uint8)
    image[:, :32] = (220, 20, 20)
    image[:, 32:] = (20, 20, 220)
    image[16:32, 24:40] = (20, 200, 20)
    return image


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def test_png_is_lossless_and_keeps_rgb_order():
    image = _scene()
    assert np.array_equal(decode_image(encode_png(image)), image)


def test_jpeg_keeps_the_picture_and_its_colours():
    image = _scene()
    data = encode_jpeg(image, 90)
    assert data[:2] == JPEG_MAGIC
    back = decode_image(data)
    assert back.shape == image.shape
    assert np.abs(back.astype(int) - image).mean() < 6
    assert back[5, 5, 0] > 180 and back[5, 60, 2] > 180  # red stays red, blue stays blue


def test_a_grey_image_decodes_as_rgb():
    grey = np.tile(np.arange(64, dtype=np.uint8), (48, 1))
    back = decode_image(encode_png(grey))
    assert back.shape == (48, 64, 3) and np.array_equal(back[:, :, 1], grey)


def test_numbers_that_are_not_bytes_are_rounded_and_clipped_and_non_finite_ones_refused():
    floats = np.full((8, 8, 3), 300.4)
    assert decode_image(encode_png(floats)).max() == 255
    with pytest.raises(InvalidImageError):
        encode_png(np.full((8, 8, 3), np.nan))
    with pytest.raises(InvalidImageError):
        encode_jpeg(np.zeros((8, 8, 4), np.uint8), 80)


def test_bytes_that_are_not_an_image_are_refused():
    with pytest.raises(InvalidImageError):
        decode_image(b"not an image at all")
    with pytest.raises(InvalidImageError):
        decode_image(encode_png(_scene())[:40])  # cut short


def test_a_file_declaring_more_pixels_than_the_limit_is_refused_before_it_is_decoded():
    side = int(MAX_IMAGE_PIXELS**0.5) + 100  # a 3 x side^2 byte image, from a few hundred bytes of file
    header = struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)
    bomb = (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", header)
        + _png_chunk(b"IDAT", zlib.compress(b"\0" * 4096))
        + _png_chunk(b"IEND", b"")
    )
    with pytest.raises(InvalidImageError, match="MP"):
        decode_image(bomb)


def test_image_files_are_read_as_rgb(tmp_path):
    path = write_png(tmp_path / "deep" / "scene.png", _scene())
    assert np.array_equal(read_image(path), _scene())
    (tmp_path / "text.png").write_text("hello")
    with pytest.raises(InvalidImageError):
        read_image(tmp_path / "text.png")


def test_shrinking_averages_fine_detail_instead_of_aliasing_it():
    stripes = np.zeros((64, 64, 3), np.uint8)
    stripes[:, ::2] = 255  # one-pixel stripes
    small = resize(stripes, (16, 16))
    assert small.shape == (16, 16, 3)
    assert np.all(np.abs(small.astype(int) - 127) <= 2)  # grey, not a stripe pattern
    assert resize(_scene(), (128, 96), cubic=True).shape == (96, 128, 3)
    with pytest.raises(InvalidImageError):
        resize(_scene(), (0, 10))


def test_drawing_marks_the_canvas_in_the_colour_asked():
    canvas = blank(40, 30)
    draw_box(canvas, (5, 5, 20, 20), (255, 0, 0), -1)
    assert tuple(canvas[10, 10]) == (255, 0, 0) and tuple(canvas[25, 30]) == (255, 255, 255)
    draw_text(canvas, (22, 2), "a ± b", (0, 0, 255))  # non-ASCII is drawn as '?', not an error
    assert (canvas[:15, 22:] != 255).any()
