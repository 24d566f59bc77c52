"""Procedural, seeded texture images: bottle labels and caps, plain colours, wood, floor tiles, books, boxes.

Images are numpy uint8 arrays of shape (rows, columns, 3); row 0 is the top of the image, which is texture
coordinate v = 1 (the OBJ convention, which both pybullet renderers follow). The cues a detector trained on
photographs keys on are painted in: labels, caps, highlights, printed text.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from types import MappingProxyType

import numpy as np

from robot_adapters.sim.meshes.profiles import BOTTLE_DEFAULT_SIZES_M, bottle_profile
from robot_adapters.sim.meshes.triangles import BOX_CELL_INSET, BOX_FACE_UV_REGIONS

# Around the circumference, u = 0 is the +x direction and u grows counter-clockwise seen from
# above; the label's logo is centred at this u, which is the -y direction (towards a camera at -y).
LABEL_FRONT_U = 0.75
BOTTLE_TEXTURE_SIZE_PX: tuple[int, int] = (256, 128)  # rows (v), columns (u)
BOX_TEXTURE_SIZE_PX: tuple[int, int] = (256, 384)  # a 2 x 3 atlas of 128 px cells


def _rgb_checked(what: str, rgb: Sequence[int]) -> np.ndarray:
    values = tuple(rgb)
    if len(values) != 3 or not all(isinstance(c, (int, np.integer)) and 0 <= c <= 255 for c in values):
        raise ValueError(f"{what} must be three integers 0..255, got {rgb!r}")
    return np.array(values, dtype=np.float32)


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """Value noise in [-1, 1]: a coarse random grid, bilinearly upsampled (wraps in columns)."""
    rows, cols = shape
    coarse = rng.uniform(-1.0, 1.0, (cells[0] + 1, cells[1] + 1)).astype(np.float32)
    coarse[:, -1] = coarse[:, 0]
    y = np.linspace(0, cells[0], rows, dtype=np.float32)
    x = np.linspace(0, cells[1], cols, endpoint=False, dtype=np.float32)
    y0 = np.minimum(y.astype(int), cells[0] - 1)
    x0 = np.minimum(x.astype(int), cells[1] - 1)
    fy, fx = (y - y0)[:, None], (x - x0)[None, :]
    top = coarse[y0][:, x0] * (1 - fx) + coarse[y0][:, x0 + 1] * fx
    bottom = coarse[y0 + 1][:, x0] * (1 - fx) + coarse[y0 + 1][:, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _luminance(rgb: np.ndarray) -> float:
    return float(0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2])


def _contrast_rgb(rgb: np.ndarray) -> np.ndarray:
    """A colour that reads clearly on `rgb`: off-white on dark or saturated colours, dark otherwise."""
    return np.array([246.0, 244.0, 236.0], np.float32) if _luminance(rgb) < 150 else rgb * 0.28


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def _v_rows(v0: float, v1: float, rows: int) -> slice:
    """Image rows that show texture coordinates v0..v1 (row 0 is v = 1)."""
    return slice(int(round((1.0 - v1) * rows)), max(int(round((1.0 - v0) * rows)), int(round((1.0 - v1) * rows)) + 1))


def _u_distance(u: np.ndarray, centre: float) -> np.ndarray:
    """Distance around the circumference, in u, wrapping at the seam."""
    d = np.abs(u - centre) % 1.0
    return np.minimum(d, 1.0 - d)


def _text_rows(
    image: np.ndarray,
    rng: np.random.Generator,
    rows: slice,
    cols: slice,
    colour: np.ndarray,
    line_px: int = 2,
    gap_px: int = 3,
    wrap: bool = True,
) -> None:
    """Rows of small rectangles of random widths, which read as printed text at a distance."""
    width = image.shape[1]
    col_start = cols.start
    col_stop = cols.stop
    for top in range(rows.start, rows.stop - line_px + 1, line_px + gap_px):
        x = col_start + int(rng.integers(0, 3))
        line_end = col_stop - int(rng.integers(0, max(1, (col_stop - col_start) // 4)))
        while x < line_end:
            word = int(rng.integers(2, 8))
            end = min(x + word, line_end)
            idx = np.arange(x, end)
            image[top : top + line_px, idx % width if wrap else idx] = colour
            x = end + int(rng.integers(1, 3))


DEFAULT_BOTTLE_PART_V: Mapping[str, tuple[float, float]] = MappingProxyType(
    bottle_profile("water", *BOTTLE_DEFAULT_SIZES_M["water"]).part_v_ranges()
)


def bottle_texture(
    body_rgb: Sequence[int],
    label_rgb: Sequence[int],
    cap_rgb: Sequence[int],
    seed: int,
    part_v: Mapping[str, tuple[float, float]] | None = None,
    size_px: tuple[int, int] = BOTTLE_TEXTURE_SIZE_PX,
) -> np.ndarray:
    """Bottle texture: plastic/glass body with a highlight stripe, a printed paper label, a ridged cap.

    `part_v` gives each part's v range; pass `profile.part_v_ranges()` of the bottle it is for (the
    default fits the default water bottle). u runs around the bottle, the logo faces LABEL_FRONT_U.
    """
    body = _rgb_checked("body_rgb", body_rgb)
    label = _rgb_checked("label_rgb", label_rgb)
    cap = _rgb_checked("cap_rgb", cap_rgb)
    layout = dict(DEFAULT_BOTTLE_PART_V if part_v is None else part_v)
    missing = {"body", "label", "cap"} - layout.keys()
    if missing:
        raise ValueError(f"part_v lacks the parts {sorted(missing)}")
    rows, cols = size_px
    rng = np.random.default_rng(seed)
    u = (np.arange(cols, dtype=np.float32) + 0.5) / cols

    image = np.empty((rows, cols, 3), np.float32)
    image[:] = body * (1.0 + 0.025 * _smooth_noise(rng, (rows, cols), (8, 8)))[..., None]
    # A window's reflection: a bright stripe just off the front plus a faint one beside it. Baked in:
    # real bottles show this streak under any room light, and neither renderer draws reflections.
    highlight = 0.65 * np.exp(-0.5 * (_u_distance(u, LABEL_FRONT_U - 0.08) / 0.018) ** 2)
    highlight += 0.30 * np.exp(-0.5 * (_u_distance(u, LABEL_FRONT_U + 0.06) / 0.010) ** 2)
    image += (255.0 - image) * highlight[None, :, None]

    # Label: label colour, stripes near its edges, a logo block at the front, small text at the back.
    label_rows = _v_rows(*layout["label"], rows)
    lr0, lr1 = label_rows.start, label_rows.stop
    height = lr1 - lr0
    ink = _contrast_rgb(label)
    # A shade between label and ink, never a new hue: the label must keep reading as one colour.
    accent = 0.55 * label + 0.45 * ink
    image[label_rows] = label * (1.0 + 0.02 * _smooth_noise(rng, (height, cols), (4, 6)))[..., None]
    stripe = max(1, round(0.06 * height))
    for frac in (0.10, 0.84):
        top = lr0 + round(frac * height)
        image[top : top + stripe] = accent
    y = (np.arange(height, dtype=np.float32) + 0.5) / height
    du = _u_distance(u, LABEL_FRONT_U)
    badge_half_u = 0.085 + 0.02 * float(rng.random())
    badge = ((du[None, :] / badge_half_u) ** 2 + ((y[:, None] - 0.5) / 0.30) ** 2) <= 1.0
    if rng.random() < 0.5:  # some brands use a panel rather than an oval badge
        badge = (du[None, :] <= badge_half_u) & (np.abs(y[:, None] - 0.5) <= 0.26)
    image[lr0:lr1][badge] = ink
    word_rows = slice(lr0 + round(0.44 * height), lr0 + round(0.56 * height) + 1)
    word_cols = np.nonzero(du <= 0.65 * badge_half_u)[0]
    image[word_rows, word_cols] = label
    small_rows = slice(lr0 + round(0.33 * height), lr0 + round(0.38 * height) + 1)
    image[small_rows, np.nonzero(du <= 0.4 * badge_half_u)[0]] = accent
    back = (LABEL_FRONT_U + 0.30) % 1.0
    text_ink = np.array([38.0, 38.0, 44.0], np.float32) if _luminance(label) > 110 else ink
    _text_rows(
        image,
        rng,
        slice(lr0 + round(0.24 * height), lr0 + round(0.80 * height)),
        slice(round(back * cols), round(back * cols) + round(0.34 * cols)),
        text_ink,
    )
    # The label is glossy paper: it keeps a fainter copy of the highlight.
    image[label_rows] += (255.0 - image[label_rows]) * (0.35 * highlight)[None, :, None]

    # Cap: fine vertical ridges (knurling) and a darker tamper ring at its lower edge.
    cap_rows = _v_rows(*layout["cap"], rows)
    ridges = 1.0 - 0.16 * (0.5 + 0.5 * np.cos(2 * math.pi * 40 * u))
    image[cap_rows] = cap[None, None, :] * ridges[None, :, None]
    ring = max(1, round(0.12 * (cap_rows.stop - cap_rows.start)))
    image[cap_rows.stop - ring : cap_rows.stop] *= 0.8
    return _to_uint8(image)


def plain_texture(rgb: Sequence[int], seed: int, size_px: tuple[int, int] = (64, 64)) -> np.ndarray:
    """A single colour with subtle low-frequency noise, so flat surfaces do not look synthetic."""
    colour = _rgb_checked("rgb", rgb)
    rng = np.random.default_rng(seed)
    shade = 1.0 + 0.03 * _smooth_noise(rng, size_px, (4, 4)) + 0.006 * rng.standard_normal(size_px, dtype=np.float32)
    return _to_uint8(colour * shade[..., None])


def wood_texture(seed: int, rgb: Sequence[int] | None = None, size_px: tuple[int, int] = (256, 256)) -> np.ndarray:
    """Table-top wood: planks along u with wavy grain and dark seams; `rgb` tints it (default oak)."""
    rng = np.random.default_rng(seed)
    rows, cols = size_px
    light = _rgb_checked("rgb", rgb) if rgb is not None else np.array([184.0, 134.0, 86.0], np.float32)
    dark = light * np.array([0.70, 0.63, 0.58], np.float32)
    y = np.arange(rows, dtype=np.float32)[:, None] / rows
    warp = 0.025 * _smooth_noise(rng, size_px, (3, 5)) + 0.006 * _smooth_noise(rng, size_px, (12, 24))
    grain = 0.5 + 0.5 * np.sin(2 * math.pi * 38 * (y + warp))
    grain = grain**3  # narrow dark late-wood lines on lighter early wood
    planks = 4
    plank = np.minimum((y * planks).astype(int), planks - 1)
    tone = rng.uniform(-0.07, 0.07, planks).astype(np.float32)[plank]
    mix = np.clip(0.25 + 0.6 * grain + tone, 0.0, 1.0)
    image = light * (1 - mix[..., None]) + dark * mix[..., None]
    image *= (1.0 + 0.04 * rng.standard_normal((rows, cols), dtype=np.float32))[..., None]
    seam = (np.abs((y * planks) - np.rint(y * planks)) * rows / planks < 0.8)[:, 0]
    image[seam] *= 0.55
    return _to_uint8(image)


def floor_texture(seed: int, rgb: Sequence[int] = (176, 170, 158), tiles: int = 8) -> np.ndarray:
    """Atlas for `write_box_obj` of a floor slab: square tiles with grout lines on its top face."""
    colour = _rgb_checked("rgb", rgb)
    rng = np.random.default_rng(seed)
    rows, cols = BOX_TEXTURE_SIZE_PX
    image = colour * (1.0 + 0.03 * _smooth_noise(rng, (rows, cols), (16, 24)))[..., None]
    top = atlas_cell("+z", image.shape)
    h, w = top[0].stop - top[0].start, top[1].stop - top[1].start
    tone = 1.0 + rng.uniform(-0.04, 0.04, (tiles, tiles)).astype(np.float32)
    ty = np.minimum(np.arange(h) * tiles // h, tiles - 1)
    tx = np.minimum(np.arange(w) * tiles // w, tiles - 1)
    image[top] *= tone[ty][:, tx][..., None]
    grout_rows = (np.arange(h) * tiles) % h < tiles
    grout_cols = (np.arange(w) * tiles) % w < tiles
    cell = image[top]
    cell[grout_rows] *= 0.75
    cell[:, grout_cols] *= 0.75
    return _to_uint8(image)


def atlas_cell(face: str, shape: tuple[int, ...]) -> tuple[slice, slice]:
    """Image rows and columns of a box face's atlas cell (without the inset)."""
    rows, cols = shape[:2]
    u0, v0, u1, v1 = BOX_FACE_UV_REGIONS[face]
    c0 = int(round((u0 - BOX_CELL_INSET) * cols))
    c1 = int(round((u1 + BOX_CELL_INSET) * cols))
    return _v_rows(v0 - BOX_CELL_INSET, v1 + BOX_CELL_INSET, rows), slice(c0, c1)


def _sub(cell: tuple[slice, slice], x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
    """Part of a cell, in fractions of it: x from its left, y from its bottom (as the viewer sees it)."""
    rs, cs = cell
    h, w = rs.stop - rs.start, cs.stop - cs.start
    return (
        slice(
            rs.start + int(round((1 - y1) * h)), rs.start + max(int(round((1 - y0) * h)), int(round((1 - y1) * h)) + 1)
        ),
        slice(cs.start + int(round(x0 * w)), cs.start + max(int(round(x1 * w)), int(round(x0 * w)) + 1)),
    )


def book_texture(cover_rgb: Sequence[int], seed: int, size_px: tuple[int, int] = BOX_TEXTURE_SIZE_PX) -> np.ndarray:
    """Atlas for `write_box_obj` of a book lying flat: size (width x, length y, thickness z).

    Front cover on +z (title block, artwork, author line), back cover on -z (blurb, barcode), spine
    on -x (title along it), page edges on +x, +y and -y.
    """
    cover = _rgb_checked("cover_rgb", cover_rgb)
    rng = np.random.default_rng(seed)
    rows, cols = size_px
    image = np.empty((rows, cols, 3), np.float32)
    image[:] = cover * (1.0 + 0.03 * _smooth_noise(rng, size_px, (6, 9)))[..., None]
    ink = _contrast_rgb(cover)
    accent = np.array(rng.permutation(cover), dtype=np.float32) * 0.6 + ink * 0.4
    dark = np.array([30.0, 30.0, 34.0], np.float32)

    front = atlas_cell("+z", image.shape)
    image[_sub(front, 0.12, 0.62, 0.88, 0.86)] = ink  # title block
    for y0, y1 in ((0.76, 0.81), (0.67, 0.72)):
        image[_sub(front, 0.2, y0, 0.8 if y0 > 0.7 else 0.64, y1)] = cover * 0.5 if _luminance(ink) > 150 else cover
    art = _sub(front, 0.25, 0.22, 0.75, 0.55)
    h, w = art[0].stop - art[0].start, art[1].stop - art[1].start
    yy, xx = np.mgrid[0:h, 0:w]
    disc = ((yy - h / 2) / (h / 2)) ** 2 + ((xx - w / 2) / (w / 2)) ** 2 <= 1.0
    image[art][disc] = accent
    image[_sub(front, 0.3, 0.08, 0.7, 0.13)] = ink  # author line

    back = atlas_cell("-z", image.shape)
    panel = _sub(back, 0.1, 0.35, 0.9, 0.9)
    image[panel] = cover * 0.85 + ink * 0.15
    _text_rows(image, rng, panel[0], slice(panel[1].start + 4, panel[1].stop - 4), ink, wrap=False)
    barcode = _sub(back, 0.55, 0.06, 0.9, 0.24)
    image[barcode] = (250.0, 250.0, 250.0)
    bar_cols = np.arange(barcode[1].start + 2, barcode[1].stop - 2)
    bars = bar_cols[rng.random(bar_cols.size) < 0.45]
    image[barcode[0].start + 2 : barcode[0].stop - 3, bars] = dark

    spine = atlas_cell("-x", image.shape)
    image[spine] = cover * 0.85
    image[_sub(spine, 0.04, 0.0, 0.07, 1.0)] = accent
    image[_sub(spine, 0.93, 0.0, 0.96, 1.0)] = accent
    image[_sub(spine, 0.2, 0.3, 0.7, 0.7)] = ink  # title along the spine
    image[_sub(spine, 0.78, 0.25, 0.88, 0.75)] = accent  # publisher mark

    paper = np.array([236.0, 230.0, 212.0], np.float32)
    for face in ("+x", "+y", "-y"):
        cell = atlas_cell(face, image.shape)
        block = _sub(cell, 0.0, 0.1, 1.0, 0.9)  # between the boards
        h = block[0].stop - block[0].start
        lines = 1.0 - 0.08 * (rng.random(h) < 0.3)
        image[block] = paper[None, None, :] * lines[:, None, None]
    return _to_uint8(image)


def box_texture(
    rgb: Sequence[int] = (186, 146, 98),
    seed: int = 0,
    print_rgb: Sequence[int] | None = None,
    size_px: tuple[int, int] = BOX_TEXTURE_SIZE_PX,
) -> np.ndarray:
    """Atlas for `write_box_obj` of a cardboard box of colour `rgb`.

    Printed panels (logo and text) on the four sides, packing tape over the flap seam on top and
    bottom. The print colour defaults to one of a few dark inks picked by `seed`.
    """
    board = _rgb_checked("rgb", rgb)
    rng = np.random.default_rng(seed)
    inks = ((28, 58, 140), (150, 28, 30), (22, 96, 52), (34, 34, 36))
    ink = _rgb_checked("print_rgb", print_rgb if print_rgb is not None else inks[int(rng.integers(len(inks)))])
    rows, cols = size_px
    # Corrugated board: blotchy tone plus faint fibre streaks.
    fibres = 0.035 * _smooth_noise(rng, size_px, (40, 3))
    tone = (
        1.0
        + 0.04 * _smooth_noise(rng, size_px, (5, 8))
        + fibres
        + 0.02 * rng.standard_normal(size_px, dtype=np.float32)
    )
    image = board * tone[..., None]
    white = np.array([238.0, 236.0, 228.0], np.float32)
    for face in ("+x", "-x", "+y", "-y"):
        cell = atlas_cell(face, image.shape)
        panel = _sub(cell, 0.12, 0.18, 0.88, 0.82)
        image[panel] = white
        image[_sub(cell, 0.18, 0.55, 0.5, 0.76)] = ink  # logo block
        _text_rows(image, rng, *_sub(cell, 0.55, 0.58, 0.84, 0.76), ink, wrap=False)  # beside the logo
        _text_rows(image, rng, *_sub(cell, 0.18, 0.24, 0.82, 0.48), ink * 0.6, wrap=False)  # product details
        image[_sub(cell, 0.0, 0.0, 1.0, 0.05)] *= 0.85  # edge where the flaps fold
    tape = board * 0.55 + np.array([214.0, 190.0, 140.0], np.float32) * 0.45 + 18.0
    for face in ("+z", "-z"):
        cell = atlas_cell(face, image.shape)
        image[_sub(cell, 0.40, 0.0, 0.60, 1.0)] = tape
        image[_sub(cell, 0.495, 0.0, 0.505, 1.0)] *= 0.7  # the gap between the flaps shows through
    return _to_uint8(image)
