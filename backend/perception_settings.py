"""The perception sections of `backend.config.Settings`: which detector, depth method and text reader run, and
how a clicked object is cut out."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, field_validator

from backend.settings_base import START_ONLY, _Section

DepthBackend = Literal["fused", "support-plane", "two-view", "depth-anything-v2", "sim-oracle"]
DetectorBackend = Literal["ssd-oidv4", "centernet-coco", "yolo", "yolo-onnx", "sim-oracle"]


class DepthCalibration(_Section):
    """Per camera: calibrated distance = scale * estimated distance + offset_m (`pepper-grasp calibrate depth`)."""

    scale: float = Field(1.0, ge=0.1, le=10.0)
    offset_m: float = Field(0.0, ge=-1.0, le=1.0)


class TextReadingSettings(_Section):
    """Reading the text printed on objects (`backend/perception/text_reader.py`): PP-OCR's networks through
    RapidOCR, from its package, on the CPU."""

    reader: Literal["rapidocr", "none"] = "rapidocr"
    # The text detector sees each image with its short side scaled to this (up for a QVGA frame, whose small
    # print it would miss, down for a photograph), and never more than max_megapixels.
    detect_side_px: int = Field(720, ge=32, le=4096)
    max_megapixels: float = Field(4.0, gt=0, le=40)
    min_read_score: float = Field(0.5, gt=0, lt=1)  # the recogniser's confidence below which a read is dropped
    # A wanted text matches an object's text when at most this share of its letters must change (text_match.py).
    match_min_similarity: float = Field(0.6, gt=0, le=1)
    upside_down: bool = True  # also read text turned half round (a box lying either way)
    threads: int = Field(2, ge=1, le=64)
    # Reading one object: its box widened by this share of its size each side (print runs to the edges), then
    # enlarged as a whole image would be. A drug name 12 px tall in a VGA frame is read this way, and missed
    # when the whole frame is read.
    object_margin_fraction: float = Field(0.15, ge=0, le=1)
    # The crop's short side is scaled to this for the text detector: about 3x for a carton in a VGA frame.
    # Measured on the label bench (seeds 11 and 12, 74 scenes): 240 px read 69 names exactly, 480 px 65.
    object_detect_side_px: int = Field(240, ge=32, le=4096)
    object_min_side_px: int = Field(16, ge=4, le=256)  # a box smaller than this on a side holds nothing legible
    # An image is read whole, then around each of at most object_reads_max detected objects (best first) whose
    # box covers no more than object_max_area_fraction of it (a larger one is read well enough whole).
    object_reads_max: int = Field(6, ge=0, le=32)
    object_max_area_fraction: float = Field(0.25, gt=0, le=1)
    # A session fetching an object by the text on it reads it on the bottom camera's close looks (the refine's),
    # at this resolution: the label bench read 0.95-1.0 of names exactly around the box at VGA, 0.1-0.25 at QVGA.
    session_read_resolution: Literal["qvga", "vga"] = "vga"
    # So many close looks whose boxes bear no print matching the text, and the object the refine came to is
    # not the named one: its place is set aside and the search goes on elsewhere.
    max_unread_looks: int = Field(4, ge=1, le=32)
    # Each close look also reads a square this wide round where the track expects the target (a carton's print
    # is small beside the whole frame, and the detector often boxes no carton).
    read_window_m: float = Field(0.2, gt=0.02, le=1.0)
    # ...and round every box the detector finds at this score, of any class: a carton stood on end is seldom a
    # "Box" at the look's score, but at 0.1 the SSD boxed one (mostly as a "Book") in 12 of 12 close views.
    proposal_score_min: float = Field(0.1, gt=0, lt=1)
    # An object seen wider than this is no object the session can fetch by its print, and is left out: the hand
    # opens 86 mm (the URDF's paddles, 4 cm out from their hinges), and a box's width measured from a look errs by
    # up to half again. (A shipping box on the floor is a "Box" too.)
    widest_named_m: float = Field(0.13, gt=0.02, le=1.0)
    # A later look's object this near a place set aside is that same object (look-alikes stand 3 cm or more
    # apart, edge to edge; a close look measures to 1-2 cm).
    set_aside_radius_m: float = Field(0.04, gt=0, le=0.5)


class ClickSegmentSettings(_Section):
    """Cutting the clicked object out of the image with no class (`backend/perception/click_segment.py`)."""

    seed_radius_px: int = Field(3, ge=1, le=32)  # round the click: certainly the object
    core_share: float = Field(0.3, gt=0, le=1)  # of the window's sides round the click: probably the object
    default_window_share: float = Field(0.4, gt=0, le=1)  # of the short side, round a photograph's click
    iterations: int = Field(8, ge=1, le=20)  # GrabCut's
    min_area_px: int = Field(30, ge=1)  # a cut smaller than this is no object
    # On the robot, the window is a square this wide where the click's ray meets the support plane: room for an
    # object the hand can take (a bottle is 0.2 m tall) and some of what is round it, whose colours GrabCut learns.
    window_side_m: float = Field(0.3, gt=0, le=2)
    # A cut wider than this where the click's ray meets the plane, nearly the window's width, has run into what is
    # round the object (a plank of the table top): it is made again in a window shrink_factor as large, at most
    # max_shrinks times. The object stands nearer than that point, so it shows wider: on the worked seed 0.2 m
    # found 0.6 of boxes and 0.89 of books, 0.28 m 0.8 and 1.0 (one cut at all: 1.0 and 1.0).
    object_max_width_m: float = Field(0.28, gt=0, le=2)
    shrink_factor: float = Field(0.6, gt=0, lt=1)
    max_shrinks: int = Field(2, ge=0, le=5)
    # Until the looks have measured the plane the object stands on, the window is sized, and the click's first
    # estimate made, on a plane this high: a table's (the scenarios' tables stand 0.3-1.0 m; the floor, the
    # plane assumed otherwise, would put a table-top object several metres off and its window a third as wide).
    assumed_plane_height_m: float = Field(0.7, ge=0, le=1.5)


class TableTopSettings(_Section):
    """A table's top and what stands on it, found by its colours in the table's box (`support_objects.py`)."""

    # Where in the table's box its top's colours are learnt: these rows (from its top, as shares of its height), the
    # middle three fifths across.
    top_rows: tuple[Annotated[float, Field(ge=0, le=1)], Annotated[float, Field(ge=0, le=1)]] = (0.1, 0.45)
    top_probability_min: float = Field(0.03, gt=0, lt=1)  # a colour the top shows less often than this is not it
    min_area_px: int = Field(25, ge=1, le=100000)  # at VGA: a blob smaller than this is texture or noise
    max_area_share: float = Field(0.08, gt=0, le=1)  # of the table's box: larger is a shadow, a plank, a neighbour
    open_px: int = Field(1, ge=0, le=32)  # the morphological opening that drops a grain's worth of stray pixels
    join_px: int = Field(4, ge=0, le=64)  # pieces of one object (its print, its board) this near are joined
    leg_px: int = Field(8, ge=1, le=64)  # a table's legs and apron, thinner than twice this, are not its top

    @field_validator("top_rows")
    @classmethod
    def _ordered(cls, v):
        if not v[0] < v[1]:
            raise ValueError(f"top_rows must run from a smaller share to a larger, got {list(v)}")
        return v


class ClickTrackSettings(_Section):
    """Finding a clicked object again in later frames by its appearance (`backend/perception/clicked_object.py`)."""

    # The patch of the last look is matched at these scales (the range changes between looks: an approach
    # drives from 3 m to 0.6 m, a look from the other camera sees it at another size).
    match_scales: tuple[float, ...] = Field((0.5, 0.7, 1.0, 1.4, 2.0), min_length=1, max_length=9)
    match_places: int = Field(3, ge=1, le=10)  # best matches cut out and compared, beside the expected place
    min_match_score: float = Field(0.3, ge=-1, le=1)  # normalised cross-correlation for a place to be tried
    # A cut is the object when its colours match the click's this well (1 - Bhattacharyya distance).
    min_similarity: float = Field(0.35, ge=0, le=1)
    similarity_tie: float = Field(0.05, ge=0, le=1)  # cuts this close in similarity: the nearer the expected place

    @field_validator("match_scales")
    @classmethod
    def _positive(cls, v):
        if any(not (0.1 <= s <= 10) for s in v):
            raise ValueError(f"match scales must lie within [0.1, 10], got {list(v)}")
        return v


class PerceptionSettings(_Section):
    """Which detector and depth method run, and their thresholds. sim-oracle is for tests and ablations."""

    detector: DetectorBackend = "ssd-oidv4"
    # yolo: a .pt file (ultralytics) ; yolo-onnx: an .onnx export; ssd-oidv4 and centernet-coco: empty = the
    # cached default (a centernet-coco path names its model.json, its weight file beside it).
    detector_model_path: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    # Matched case-insensitively against the model's label map ("Bottle" in OpenImages, "bottle" in COCO).
    target_label: str = Field("bottle", min_length=1, max_length=100)
    # The text printed on the target that sessions fetch ("Ibuprofen": the Box that says it), read on the close
    # looks (`backend/planner/name_check.py`); None: the class alone decides.
    target_text: str | None = Field(None, min_length=1, max_length=200)
    tiles: bool = True  # the SSD also runs on 2x2 overlapping tiles: small, far objects
    # A candidate needs search_score_min in the frame; it is confirmed when the look score (the mean of
    # its frame score and its scores in crops zoomed to zoom_factors times its size) reaches
    # confirm_score_min. Measured: vases reach 0.38 as a look, bottles within 1 m 0.40+.
    search_score_min: float = Field(0.3, gt=0, lt=1)
    confirm_score_min: float = Field(0.4, gt=0, lt=1)
    zoom_factors: tuple[Annotated[float, Field(ge=1.0, le=8.0)], ...] = Field((2.0, 3.0), max_length=6)
    # Depth per camera. fused = support plane and two views, weighed by their uncertainties. The bottom
    # camera sees the bottle from 0.3-0.5 m, where a detector's box stops short of the foot and biases the
    # support plane (4.7 cm RMSE measured, against 1.6 cm for two views alone).
    depth_top: DepthBackend = "fused"
    depth_bottom: DepthBackend = "two-view"
    # Support plane assumed until one is measured (two views measure it): 0 = the floor.
    support_height_m: float = Field(0.0, ge=0, le=2.0)
    # Error models the estimators report uncertainties with.
    tilt_error_rad: float = Field(math.radians(1.0), ge=0, le=0.5)
    odometry_error_m: float = Field(0.01, ge=0, le=1.0)
    pixel_error_px: float = Field(1.5, ge=0, le=100)
    # A second look is taken this far sideways per metre of range (bounded), so two views stay useful far out.
    baseline_per_range: float = Field(0.15, gt=0, le=1.0)
    baseline_min_m: float = Field(0.10, gt=0, le=1.0)
    baseline_max_m: float = Field(0.30, gt=0, le=2.0)
    # The first bottom-camera look replaces the top camera's track, unless it lands further from it than this
    # (or the track's 3-sigma gate, if wider): then it is held, and the next bottom look decides (beside it:
    # the two replace the track; beside the track: the held look was of another object).
    bottom_handover_gate_m: float = Field(0.15, gt=0, le=2.0)
    # A look with several confirmed boxes measures up to this many, nearest the track first, for one that agrees.
    max_boxes_measured: int = Field(3, ge=1, le=10)
    # Depth Anything V2 (metric indoor, transformers folder); the reference's max_depth: top 20, bottom 13.
    depth_anything_model_dir: str = Field("", max_length=4096, json_schema_extra=START_ONLY)
    depth_anything_max_depth_top_m: float = Field(20.0, gt=0, le=100)
    depth_anything_max_depth_bottom_m: float = Field(13.0, gt=0, le=100)
    depth_anything_input_size_px: int = Field(252, ge=14, le=2048)
    depth_calibration_top: DepthCalibration = DepthCalibration()
    depth_calibration_bottom: DepthCalibration = DepthCalibration()
    text: TextReadingSettings = TextReadingSettings()
    click: ClickSegmentSettings = ClickSegmentSettings()
    click_track: ClickTrackSettings = ClickTrackSettings()
    table_top: TableTopSettings = TableTopSettings()
