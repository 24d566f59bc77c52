"""Learned perception: YOLO detectors (through ultralytics, and through plain onnxruntime) and Depth Anything V2.

Nothing is downloaded. The YOLO networks are built from the yaml files inside the ultralytics package and
the Depth Anything network is a tiny one, all with random weights: these tests check the plumbing
(loading, pre- and post-processing, output layouts, geometry, errors), not accuracy. Tests of pure
functions (decoders, letterbox, the robust box read) need numpy only; the others skip without the
`ml` extra (pip install -e '.[ml]').
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from backend.errors import DepthError, DetectorConfigError, InvalidImageError
from backend.geometry.camera import PinholeCamera
from backend.perception import depth_anything as dav2
from backend.perception import yolo
from backend.perception.depth import DepthEstimate
from backend.perception.detection import Detection
from robot_adapters.interface import BasePose, CameraFrame
from tests.support.tiny_models import TINY_MAX_DEPTH_M, tiny_depth_anything

OFFLINE_ENV = {"YOLO_OFFLINE": "1", "YOLO_AUTOINSTALL": "False", "YOLO_VERBOSE": "False", "HF_HUB_OFFLINE": "1"}
YOLO_INPUT_PX = 320
FRAME_HW_PX = (240, 320)
COCO_CLASSES = 80
IOU_OFF_GRID = 0.47  # an NMS threshold no IoU of stride-aligned boxes is likely to hit exactly


def _require(*modules: str) -> None:
    """Skip unless every module imports (a half-installed ml extra can fail with other errors than ImportError)."""
    for key, value in OFFLINE_ENV.items():
        os.environ.setdefault(key, value)
    for name in modules:
        try:
            pytest.importorskip(name)
        except pytest.skip.Exception:
            raise
        except Exception as exc:  # e.g. a torchvision built for another torch raises RuntimeError on import
            pytest.skip(f"{name} does not import here: {type(exc).__name__}: {exc}")


# ------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A simulated top-camera frame of the bottle on its table from 0.7 m, and the bottle's oracle box."""
    from backend.config import SimSettings
    from backend.perception.oracles import SegmentationDetector
    from robot_adapters.sim.scenario import generate_world, load_scenario
    from robot_adapters.sim.session import SimSession

    world = generate_world(load_scenario(), 0)
    bx, by, _ = world.target.position_m
    world = dataclasses.replace(world, robot_start=(bx - 0.7, by, 0.0))
    with SimSession(world, SimSettings(realtime_factor=0.0), tmp_path_factory.mktemp("assets")) as sim:
        sim.adapter.connect()
        b = sim.truth.target_in_base()
        sim.adapter.move_to(0.0, 0.0, math.atan2(b[1], b[0]))
        sim.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [0.0, 0.35], 0.5)
        frame = sim.adapter.camera_frame()
        (box,) = SegmentationDetector(sim.truth).detect(frame.image_rgb)
    assert frame.image_rgb.shape[:2] == FRAME_HW_PX
    return frame, box


def _export_onnx(pt: Path, **options) -> Path:
    """The checkpoint exported next to itself as a fixed 320 px ONNX graph (the exporter's tracer warnings hidden)."""
    from ultralytics import YOLO

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Path(YOLO(pt).export(format="onnx", imgsz=YOLO_INPUT_PX, verbose=False, **options))


@pytest.fixture(scope="module")
def yolo_files(tmp_path_factory):
    """A YOLOv8n with random weights and COCO names, as a .pt and its 320 px ONNX export."""
    os.environ.setdefault("YOLO_CONFIG_DIR", str(tmp_path_factory.mktemp("ultralytics-settings")))  # read on import
    _require("torch", "ultralytics", "onnx", "onnxruntime")
    import torch
    import ultralytics
    import yaml
    from ultralytics import YOLO

    coco = yaml.safe_load((Path(ultralytics.__file__).parent / "cfg" / "datasets" / "coco.yaml").read_text())
    folder = tmp_path_factory.mktemp("yolo")
    torch.manual_seed(0)
    model = YOLO("yolov8n.yaml")  # a yaml shipped inside the package: built here, nothing fetched
    model.model.names = coco["names"]
    pt = folder / "yolov8n-random.pt"
    model.save(pt)
    return pt, _export_onnx(pt)


@pytest.fixture(scope="module")
def yolo_end2end_onnx(tmp_path_factory, yolo_files):
    """A YOLOv10n with random weights exported end to end (NMS-free head): output [1, 300, 6]."""
    import torch
    from ultralytics import YOLO

    folder = tmp_path_factory.mktemp("yolov10")
    torch.manual_seed(0)
    model = YOLO("yolov10n.yaml")
    pt = folder / "yolov10n-random.pt"
    model.save(pt)
    return _export_onnx(pt, nms=False)


@pytest.fixture(scope="module")
def dav2_dir(tmp_path_factory):
    """A tiny randomly initialised Depth Anything V2 metric model (max depth 20 m), saved without a processor."""
    _require("torch", "transformers", "transformers.models.depth_anything.modeling_depth_anything")
    return tiny_depth_anything(tmp_path_factory.mktemp("dav2"))


def _assert_detections_fit(detections: list[Detection], width: int, height: int) -> None:
    assert isinstance(detections, list)
    for d in detections:
        assert isinstance(d, Detection) and isinstance(d.label, str) and isinstance(d.score, float)
        x0, y0, x1, y1 = d.box_xyxy_px
        assert 0.0 <= x0 <= x1 <= width and 0.0 <= y0 <= y1 <= height
        assert 0.0 <= d.score <= 1.0
    scores = [d.score for d in detections]
    assert scores == sorted(scores, reverse=True)


def _untied(output: np.ndarray, seed: int = 0) -> np.ndarray:
    """The output with distinct class scores (random weights give many exact ties, which NMS breaks arbitrarily)."""
    out = np.array(output, dtype=np.float32)
    rng = np.random.default_rng(seed)
    scores = out[0, yolo.BOX_VALUES :]
    out[0, yolo.BOX_VALUES :] = scores + (
        rng.permutation(scores.size).reshape(scores.shape) / scores.size * 1e-3
    ).astype(np.float32)
    return out


# ------------------------------------------------------------------------------ YOLO: pure functions


def _v8_output(boxes_cxcywh: list[tuple[float, float, float, float]], scores: list[list[float]]) -> np.ndarray:
    """A [1, 4 + nc, N] output: one column per anchor."""
    return np.concatenate([np.asarray(boxes_cxcywh, float).T, np.asarray(scores, float).T])[None].astype(np.float32)


def test_the_v8_layout_is_box_centre_size_then_class_scores_and_maps_back_through_the_letterbox():
    # One confident box centred at (160, 160) in the 320 px input, 40 x 80, class 1; two weak anchors.
    output = _v8_output(
        [(160, 160, 40, 80), (50, 50, 10, 10), (250, 250, 20, 20)], [[0.1, 0.9, 0.0], [0.2, 0.1, 0.1], [0.0, 0.0, 0.05]]
    )
    boxes, scores, classes = yolo.postprocess(output, score_threshold=0.3, iou_threshold=0.5)
    np.testing.assert_allclose(boxes, [[140, 120, 180, 200]])
    assert scores.tolist() == pytest.approx([0.9]) and classes.tolist() == [1]
    # A 320 x 240 frame sits in the square input with 40 px of grey above and below, unscaled.
    box = yolo.letterbox_geometry(FRAME_HW_PX, (YOLO_INPUT_PX, YOLO_INPUT_PX))
    np.testing.assert_allclose(box.to_image(boxes, 320, 240), [[140, 80, 180, 160]])


def test_v8_nms_is_per_class_and_keeps_the_best_box():
    same_place = [(100, 100, 50, 50), (102, 101, 50, 50), (100, 100, 50, 50)]
    output = _v8_output(same_place, [[0.8, 0.0], [0.7, 0.0], [0.0, 0.6]])
    boxes, scores, classes = yolo.postprocess(output, score_threshold=0.3, iou_threshold=0.5)
    assert classes.tolist() == [0, 1]  # the second class-0 box overlaps the first; class 1 is kept beside it
    assert scores.tolist() == pytest.approx([0.8, 0.6])


def test_a_class_mask_makes_each_anchor_take_its_best_allowed_class():
    output = _v8_output([(100, 100, 50, 50)], [[0.9, 0.4, 0.0]])
    _, scores, classes = yolo.postprocess(output, 0.3, 0.5, class_mask=np.array([False, True, False]))
    assert classes.tolist() == [1] and scores.tolist() == pytest.approx([0.4])
    _, scores, _ = yolo.postprocess(output, 0.5, 0.5, class_mask=np.array([False, True, False]))
    assert scores.size == 0


def test_the_end2end_layout_is_corner_boxes_score_class_and_gets_no_further_nms():
    rows = [
        [10, 20, 60, 120, 0.5, 39],
        [12, 22, 62, 122, 0.7, 39],  # overlaps the first: the model's own NMS kept both, so do we
        [200, 50, 240, 90, 0.2, 0],  # below the threshold
        [0, 0, 0, 0, 0.0, 0],  # padding rows of a fixed-size output
    ]
    output = np.asarray(rows, dtype=np.float32)[None]
    assert yolo.is_end2end_layout(output.shape)
    boxes, scores, classes = yolo.postprocess(output, score_threshold=0.3, iou_threshold=0.5)
    np.testing.assert_allclose(boxes, [[12, 22, 62, 122], [10, 20, 60, 120]])
    assert scores.tolist() == pytest.approx([0.7, 0.5]) and classes.tolist() == [39, 39]
    mask = np.zeros(COCO_CLASSES, dtype=bool)
    mask[0] = True
    assert yolo.postprocess(output, 0.1, 0.5, class_mask=mask)[2].tolist() == [0]


def test_the_layout_is_told_from_the_shape_or_the_metadata():
    assert not yolo.is_end2end_layout((1, 84, 2100))  # YOLOv8/11, 80 classes, 320 px input
    assert yolo.is_end2end_layout((1, 300, 6))  # YOLOv10 end to end
    assert not yolo.is_end2end_layout((1, 6, 2100))  # a two-class YOLOv8 also has a 6
    assert yolo.is_end2end_layout((1, 6, 6), end2end=True)
    with pytest.raises(DetectorConfigError, match=r"\[1, 4 \+ nc, N\]"):
        yolo.is_end2end_layout((84,))


def test_letterbox_keeps_the_aspect_centres_the_image_and_pads_grey():
    image = np.full((240, 320, 3), 200, dtype=np.uint8)
    blob, box = yolo.letterbox(image, (YOLO_INPUT_PX, YOLO_INPUT_PX))
    assert blob.shape == (1, 3, 320, 320) and blob.dtype == np.float32
    assert (box.scale_x, box.scale_y, box.pad_x_px, box.pad_y_px) == (1.0, 1.0, 0, 40)
    assert np.allclose(blob[0, :, :40], 114 / 255) and np.allclose(blob[0, :, 280:], 114 / 255)
    assert np.allclose(blob[0, :, 40:280], 200 / 255)
    # A VGA frame is halved; boxes map back exactly.
    box = yolo.letterbox_geometry((480, 640), (YOLO_INPUT_PX, YOLO_INPUT_PX))
    assert (box.scale_x, box.pad_y_px) == (0.5, 40)
    np.testing.assert_allclose(box.to_image([[10, 50, 110, 250]], 640, 480), [[20, 20, 220, 420]])


def test_names_are_read_as_ultralytics_writes_them():
    assert yolo.parse_names("{0: 'person', 1: 'bicycle', 3: 'motorcycle'}") == ["person", "bicycle", "2", "motorcycle"]
    assert yolo.parse_names({0: "a"}) == ["a"] and yolo.parse_names(["a", "b"]) == ["a", "b"]
    with pytest.raises(DetectorConfigError, match="unknown labels"):
        yolo.class_mask(["person", "bottle"], ["bottel"])


# --------------------------------------------------------------------------- YOLO: bad input (no ml)


@pytest.mark.parametrize("detector", [yolo.YoloDetector, yolo.OnnxYoloDetector])
def test_a_missing_model_file_is_refused_with_how_to_get_one(detector, tmp_path):
    with pytest.raises(DetectorConfigError, match=r"does not exist.*AGPL-3\.0.*export") as error:
        detector(tmp_path / "yolo11n.onnx")
    assert "yolo11n.onnx" in str(error.value)
    with pytest.raises(DetectorConfigError, match="folder"):
        detector(tmp_path)


def test_a_file_of_the_wrong_type_is_refused(tmp_path):
    weights = tmp_path / "weights.txt"
    weights.write_text("not a model")
    with pytest.raises(DetectorConfigError, match=r"'\.txt'.*\.pt or \.onnx"):
        yolo.YoloDetector(weights)
    pt = tmp_path / "model.pt"
    pt.write_bytes(b"\0")
    with pytest.raises(DetectorConfigError, match=r"expected \.onnx"):
        yolo.OnnxYoloDetector(pt)


@pytest.mark.parametrize(
    ("package", "make"),
    [
        ("onnxruntime", lambda path: yolo.OnnxYoloDetector(path)),
        ("ultralytics", lambda path: yolo.YoloDetector(path)),
    ],
)
def test_a_missing_package_says_to_install_the_ml_extra(package, make, tmp_path, monkeypatch):
    model = tmp_path / "model.onnx"
    model.write_bytes(b"\0")
    for name in [m for m in sys.modules if m == package or m.startswith(package + ".")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, package, None)  # `import package` now raises ImportError
    with pytest.raises(ImportError, match=r"pip install -e '\.\[ml\]'"):
        make(model)


def test_depth_anything_without_transformers_says_to_install_the_ml_extra(tmp_path, monkeypatch):
    (tmp_path / "config.json").write_text("{}")
    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[ml\]'"):
        dav2.DepthAnythingDepth(tmp_path)


# -------------------------------------------------------------------------- YOLO: real random models


def test_all_three_paths_detect_on_a_rendered_frame(yolo_files, rendered):
    frame, _ = rendered
    pt, onnx = yolo_files
    height, width = FRAME_HW_PX
    for detector in (
        yolo.YoloDetector(pt, score_threshold=0.0),
        yolo.YoloDetector(onnx, score_threshold=0.0),
        yolo.OnnxYoloDetector(onnx, score_threshold=0.0),
    ):
        detections = detector.detect(frame.image_rgb)
        assert 0 < len(detections) <= yolo.MAX_DETECTIONS, detector.name
        _assert_detections_fit(detections, width, height)


def test_labels_come_from_the_model_and_target_labels_filter_them(yolo_files, rendered):
    frame, _ = rendered
    pt, onnx = yolo_files
    for detector in (
        yolo.YoloDetector(pt, 0.0, target_labels=["bottle"]),
        yolo.OnnxYoloDetector(onnx, 0.0, target_labels=["bottle"]),
    ):
        assert len(detector.labels) == COCO_CLASSES and detector.labels[yolo.COCO_BOTTLE_CLASS_ID] == "bottle"
        detections = detector.detect(frame.image_rgb)
        assert detections and {d.label for d in detections} == {"bottle"}
    renamed = [f"class-{i}" for i in range(COCO_CLASSES)]
    assert yolo.OnnxYoloDetector(onnx, labels=renamed).labels == renamed
    with pytest.raises(DetectorConfigError, match="3 labels for"):
        yolo.OnnxYoloDetector(onnx, labels=["a", "b", "c"])


def test_the_two_onnx_paths_feed_the_network_the_same_input(yolo_files, rendered):
    frame, _ = rendered
    pt, onnx = yolo_files
    through_ultralytics = yolo.YoloDetector(onnx).raw_output(frame.image_rgb)
    through_numpy = yolo.OnnxYoloDetector(onnx).raw_output(frame.image_rgb)
    assert through_numpy.shape == (1, 4 + COCO_CLASSES, 2100)  # 40^2 + 20^2 + 10^2 anchors at 320 px
    np.testing.assert_allclose(through_numpy, through_ultralytics, atol=1e-5)
    # The .pt (fused in PyTorch) computes the same function as its export.
    np.testing.assert_allclose(yolo.YoloDetector(pt).raw_output(frame.image_rgb), through_numpy, atol=1e-3)


@pytest.mark.parametrize("target", [None, ["bottle", "cup"]], ids=["all-classes", "bottle-and-cup"])
def test_the_two_onnx_paths_agree_on_the_boxes(yolo_files, rendered, target):
    frame, _ = rendered
    _, onnx = yolo_files
    output = _untied(yolo.OnnxYoloDetector(onnx).raw_output(frame.image_rgb))
    # Random weights put boxes on the stride grid, where IoUs of exactly 1/2 are common; ultralytics computes
    # them in float32 with a class offset, so a threshold of exactly 0.5 would compare rounding, not logic.
    settings = {"score_threshold": 0.0, "iou_threshold": IOU_OFF_GRID, "target_labels": target}
    a = yolo.YoloDetector(onnx, **settings).detections_from_output(output, FRAME_HW_PX)
    b = yolo.OnnxYoloDetector(onnx, **settings).detections_from_output(output, FRAME_HW_PX)
    assert len(a) == len(b) > 0
    for x, y in zip(a, b, strict=True):
        assert x.label == y.label and x.score == pytest.approx(y.score, abs=1e-6)
        np.testing.assert_allclose(x.box_xyxy_px, y.box_xyxy_px, atol=1.0)


def test_the_numpy_decoder_matches_ultralytics_nms_on_a_dense_synthetic_output(yolo_files):
    _, onnx = yolo_files
    rng = np.random.default_rng(1)
    n = 2100
    boxes = np.stack([rng.uniform(0, 320, n), rng.uniform(40, 280, n), rng.uniform(5, 80, n), rng.uniform(5, 120, n)])
    scores = rng.permutation(n * COCO_CLASSES).reshape(COCO_CLASSES, n) / (n * COCO_CLASSES) * 0.9
    output = np.concatenate([boxes, scores])[None].astype(np.float32)
    for threshold in (0.3, 0.85):
        a = yolo.YoloDetector(onnx, score_threshold=threshold).detections_from_output(output, FRAME_HW_PX)
        b = yolo.OnnxYoloDetector(onnx, score_threshold=threshold).detections_from_output(output, FRAME_HW_PX)
        assert [d.label for d in a] == [d.label for d in b]
        np.testing.assert_allclose([d.box_xyxy_px for d in a], [d.box_xyxy_px for d in b], atol=1e-3)


def test_a_real_end2end_export_is_read_as_such(yolo_end2end_onnx, rendered):
    frame, _ = rendered
    numpy_path = yolo.OnnxYoloDetector(yolo_end2end_onnx, score_threshold=0.0)
    assert numpy_path.end2end is True
    output = numpy_path.raw_output(frame.image_rgb)
    assert output.shape == (1, yolo.MAX_DETECTIONS, 6)
    ultralytics_path = yolo.YoloDetector(yolo_end2end_onnx, score_threshold=0.0)
    a = ultralytics_path.detections_from_output(output, FRAME_HW_PX)
    b = numpy_path.detections_from_output(output, FRAME_HW_PX)
    _assert_detections_fit(b, FRAME_HW_PX[1], FRAME_HW_PX[0])
    assert len(a) == len(b) > 0
    # The model's own top-k order is kept up to ties; compare as sets.
    a_sorted, b_sorted = (sorted((d.label, d.box_xyxy_px) for d in ds) for ds in (a, b))
    assert [label for label, _ in a_sorted] == [label for label, _ in b_sorted]
    np.testing.assert_allclose([box for _, box in a_sorted], [box for _, box in b_sorted], atol=1e-3)


def test_a_corrupt_model_file_is_refused_clearly(tmp_path, yolo_files):
    onnx = tmp_path / "broken.onnx"
    onnx.write_bytes(b"this is not a protobuf" * 10)
    pt = tmp_path / "broken.pt"
    pt.write_bytes(b"\x80\x04not a pickle")
    with pytest.raises(DetectorConfigError, match="not a loadable ONNX model"):
        yolo.OnnxYoloDetector(onnx)
    for path in (onnx, pt):
        with pytest.raises(DetectorConfigError, match="could not be loaded as an ultralytics YOLO model"):
            yolo.YoloDetector(path)


def test_images_are_checked_and_settings_validated(yolo_files):
    _, onnx = yolo_files
    detector = yolo.OnnxYoloDetector(onnx)
    with pytest.raises(InvalidImageError):
        detector.detect(np.zeros((240, 320), dtype=np.uint8))
    for make in (yolo.OnnxYoloDetector, yolo.YoloDetector):
        with pytest.raises(DetectorConfigError, match=r"fixed \(320, 320\) input"):
            make(onnx, imgsz=640)
    with pytest.raises(DetectorConfigError, match="score_threshold"):
        yolo.OnnxYoloDetector(onnx, score_threshold=1.5)


# ------------------------------------------------------------------ Depth Anything: the box read (pure)


def test_the_box_read_finds_a_thin_near_object_whose_box_centre_shows_the_wall():
    """A 6 px wide bottle 1 m away, off the middle of its 40 px box, in front of a wall at 3 m; the
    column under the box centre is a blurred edge (2 m), as monocular depth renders depth steps."""
    rng = np.random.default_rng(0)
    depth = 3.0 + rng.normal(0.0, 0.03, (240, 320))
    depth[60:140, 122:128] = 1.0 + rng.normal(0.0, 0.01, (80, 6))
    depth[60:140, 120:122] = 2.0
    box = (100.0, 50.0, 140.0, 150.0)
    centre_col, centre_row = (int(v) for v in Detection("bottle", 1.0, box).centre_px)
    assert depth[centre_row, centre_col] == 2.0  # the reference's centre-pixel read: neither surface
    read = dav2.read_box_depth(depth, box)
    assert read.depth_m == pytest.approx(1.0, abs=0.01)
    assert read.spread_m < 0.03 and 0.3 < read.near_fraction < 0.6
    assert np.median(depth[dav2.strip_pixels(box, 320, 240)]) > 2.0  # a plain median reads the wall


def test_a_box_on_one_surface_reads_its_median_without_a_near_bias():
    rng = np.random.default_rng(1)
    depth = 1.5 + rng.normal(0.0, 0.02, (240, 320))
    read = dav2.read_box_depth(depth, (100, 50, 160, 150))
    assert read.near_fraction == 1.0
    assert read.depth_m == pytest.approx(1.5, abs=0.005) and read.spread_m == pytest.approx(0.02, rel=0.3)


def test_a_few_near_pixels_are_noise_not_the_object():
    depth = np.full((240, 320), 2.0)
    depth[70:72, 112:116] = 0.5  # 8 of the strip's 960 pixels
    assert dav2.read_box_depth(depth, (100, 50, 140, 150)).depth_m == pytest.approx(2.0)


def test_the_strip_is_the_inner_40_percent_by_20_to_80_percent_and_at_least_a_pixel():
    rows, cols = dav2.strip_pixels((100, 50, 140, 150), 320, 240)
    assert (rows.start, rows.stop, cols.start, cols.stop) == (70, 130, 112, 128)
    rows, cols = dav2.strip_pixels((10.2, 10.2, 10.6, 10.6), 320, 240)
    assert (rows.stop - rows.start, cols.stop - cols.start) == (1, 1)
    rows, cols = dav2.strip_pixels((290, 200, 350, 280), 320, 240)  # partly off the image: clipped
    assert cols.stop == 320 and rows.stop == 240
    with pytest.raises(DepthError, match="outside"):
        dav2.strip_pixels((400, 300, 440, 340), 320, 240)
    with pytest.raises(DepthError, match="empty"):
        dav2.read_box_depth(np.ones((240, 320)), (10, 10, 10, 20))
    with pytest.raises(DepthError, match="no positive depth"):
        dav2.read_box_depth(np.zeros((240, 320)), (10, 10, 50, 50))


def _cylinder_scene(pitch_rad: float = 0.3):
    """A frame from a camera 1.1 m up, pitched down, and the Z-depth map of a 7 cm wide upright cylinder
    1 m ahead (a bottle) in front of a wall 3 m ahead, by ray casting; the cylinder's box and axis."""
    camera = PinholeCamera.from_fov(320, 240, 57.2, 44.3)
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    optical_in_level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # z forward, x right, y down
    pitch_down = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    T = np.eye(4)
    T[:3, :3] = pitch_down @ optical_in_level
    T[:3, 3] = (0.0, 0.0, 1.1)
    axis_xy, radius, z_range, wall_x = np.array([1.0, 0.05]), 0.035, (0.70, 0.95), 3.0
    v, u = np.mgrid[0:240, 0:320]
    rays_camera = camera.pixel_to_ray(np.stack([u.ravel(), v.ravel()], axis=-1).astype(float))
    d = rays_camera @ T[:3, :3].T
    o = T[:3, 3]
    w = o[:2] - axis_xy
    a = (d[:, :2] ** 2).sum(1)
    b = 2 * (d[:, :2] @ w)
    disc = b * b - 4 * a * (w @ w - radius**2)
    t_cyl = np.where(disc >= 0, (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a), np.inf)
    z_hit = o[2] + t_cyl * d[:, 2]
    on_cylinder = np.isfinite(t_cyl) & (t_cyl > 0) & (z_hit >= z_range[0]) & (z_hit <= z_range[1])
    t = np.where(on_cylinder, t_cyl, (wall_x - o[0]) / d[:, 0])
    depth = (t * rays_camera[:, 2]).reshape(240, 320)  # Z along the optical axis, as the model predicts
    rows, cols = np.nonzero(on_cylinder.reshape(240, 320))
    box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
    frame = CameraFrame("top", np.zeros((240, 320, 3), np.uint8), camera, 0.0, {}, BasePose(), T)
    return frame, depth, Detection("bottle", 1.0, box), axis_xy, radius, z_range


def test_the_estimate_is_the_objects_axis_on_the_box_centre_ray():
    frame, depth, detection, axis_xy, radius, z_range = _cylinder_scene()
    estimate = dav2.estimate_from_depth_map(frame, detection, depth)
    assert estimate.method == "depth-anything-v2"
    # Z converted to range along the ray, and moved from the visible surface to the axis.
    assert np.linalg.norm(estimate.point_base_m[:2] - axis_xy) < 0.01
    assert z_range[0] < estimate.point_base_m[2] < z_range[1]
    camera = frame.T_base_camera[:3, 3]
    assert estimate.distance_m == pytest.approx(np.linalg.norm(estimate.point_base_m - camera))
    assert estimate.object_height_m == pytest.approx(z_range[1] - z_range[0], abs=0.03)
    assert estimate.support_height_m == pytest.approx(z_range[0], abs=0.03)
    # Without the move from the visible surface to the axis, the point would be about a radius short.
    camera_to_point = estimate.point_base_m - camera
    radius_estimate = (
        0.5 * detection.width_px * float(camera_to_point @ frame.T_base_camera[:3, 2]) / frame.intrinsics.fx_px
    )
    surface = camera + camera_to_point * (1.0 - radius_estimate / estimate.distance_m)
    assert np.linalg.norm(surface[:2] - axis_xy) == pytest.approx(radius, abs=0.01)
    assert 0 < estimate.uncertainty_m < 0.2 * estimate.distance_m


def test_a_depth_map_of_another_size_is_refused():
    frame, depth, detection, *_ = _cylinder_scene()
    with pytest.raises(DepthError, match="depth map"):
        dav2.estimate_from_depth_map(frame, detection, depth[:100])


def test_a_missing_model_folder_says_where_to_get_the_hf_checkpoint(tmp_path):
    with pytest.raises(DepthError, match=r"does not exist.*-hf.*hf download.*Metric-Indoor-Small-hf") as error:
        dav2.DepthAnythingDepth(tmp_path / "dav2-metric-indoor-small")
    assert "dav2-metric-indoor-small" in str(error.value)
    with pytest.raises(DepthError, match="has no config.json"):
        dav2.DepthAnythingDepth(tmp_path)


def test_the_network_input_is_a_multiple_of_14_with_the_shorter_side_asked_for():
    assert dav2.network_input_size((240, 320), 252) == (252, 336)
    assert dav2.network_input_size((480, 640), 252) == (252, 336)
    assert dav2.network_input_size((240, 320), 518) == (518, 686)


# -------------------------------------------------------------------- Depth Anything: a tiny network


def test_the_dense_map_has_the_frames_size_and_the_models_range(dav2_dir, rendered):
    frame, _ = rendered
    estimator = dav2.DepthAnythingDepth(dav2_dir, device="cpu")
    depth = estimator.dense(frame)
    assert depth.shape == FRAME_HW_PX and depth.dtype == np.float32
    assert 0.0 <= depth.min() and depth.max() <= TINY_MAX_DEPTH_M and depth.std() > 0
    # max_depth_m rescales the whole map: the metric head is sigmoid * max_depth.
    rescaled = dav2.DepthAnythingDepth(dav2_dir, max_depth_m=13.0, device="cpu").dense(frame)
    assert rescaled.max() <= 13.0
    np.testing.assert_allclose(rescaled, depth * 13.0 / TINY_MAX_DEPTH_M, rtol=1e-5, atol=1e-5)
    calibrated = dav2.DepthAnythingDepth(dav2_dir, scale=0.5, offset_m=0.1, device="cpu").dense(frame)
    np.testing.assert_allclose(calibrated, 0.5 * depth + 0.1, rtol=1e-5, atol=1e-5)


def test_estimate_gives_a_finite_distance_with_an_uncertainty(dav2_dir, rendered):
    frame, bottle_box = rendered
    estimate = dav2.DepthAnythingDepth(dav2_dir, device="cpu").estimate(frame, bottle_box)
    assert isinstance(estimate, DepthEstimate) and estimate.method == "depth-anything-v2"
    assert math.isfinite(estimate.distance_m) and estimate.distance_m > 0
    assert math.isfinite(estimate.uncertainty_m) and estimate.uncertainty_m > 0
    assert estimate.point_base_m.shape == (3,) and np.all(np.isfinite(estimate.point_base_m))


def test_the_folders_image_processor_and_the_built_in_preprocessing_agree(dav2_dir, rendered, tmp_path):
    frame, _ = rendered
    with_processor = tiny_depth_anything(tmp_path, processor=True)
    a = dav2.DepthAnythingDepth(with_processor, device="cpu").dense(frame)
    b = dav2.DepthAnythingDepth(dav2_dir, device="cpu").dense(frame)
    # The processor resizes with Pillow's bicubic kernel, the built-in path with OpenCV's: a hair apart.
    np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3)


def test_a_relative_depth_model_is_refused(tmp_path, dav2_dir):
    relative = tiny_depth_anything(tmp_path, depth_type="relative")
    with pytest.raises(DepthError, match="relative-depth"):
        dav2.DepthAnythingDepth(relative, device="cpu")


def test_a_folder_with_a_broken_checkpoint_is_refused(tmp_path, dav2_dir):
    (tmp_path / "config.json").write_text((dav2_dir / "config.json").read_text())
    (tmp_path / "model.safetensors").write_bytes(b"truncated")
    with pytest.raises(DepthError, match="not a loadable transformers depth model"):
        dav2.DepthAnythingDepth(tmp_path, device="cpu")
