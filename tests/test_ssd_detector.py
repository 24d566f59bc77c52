"""The embedded SSD-MobileNetV2 detector: anchors, decoding, NMS, image checks, the model cache, and
the real model on rendered scenes.

Tests marked `needs_model` use the real weights from the default cache (fetched once per machine,
about 33 MB of download); every other test runs offline on synthetic data.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import tarfile
from pathlib import Path

import numpy as np
import pytest

from backend.errors import InvalidImageError, ModelFetchError, ModelHashError, PepperGraspError, UnknownModelError
from backend.perception import ssd_mobilenet as ssd
from backend.perception.detection import Detection, box_iou, check_image, nms
from models import registry
from models.registry import MODELS, ModelSpec, cache_path, fetch, labels_path, load_label_map

needs_model = pytest.mark.needs_model

# ---------------------------------------------------------------------------------------------- anchors


def test_there_are_1917_anchors_one_per_model_output_row():
    assert ssd.anchors().shape == (ssd.NUM_ANCHORS, 4) == (1917, 4)


def test_every_anchor_centre_lies_inside_the_image_and_every_size_is_positive():
    a = ssd.anchors()
    assert np.all((a[:, :2] > 0.0) & (a[:, :2] < 1.0))
    assert np.all(a[:, 2:] > 0.0)


def test_six_layers_from_a_19x19_grid_down_to_1x1_with_3_then_6_anchors_per_cell():
    layers = ssd.anchor_layers()
    assert [layer.grid_size for layer in layers] == [19, 10, 5, 3, 2, 1]
    assert [len(layer.anchor_shapes) for layer in layers] == [3, 6, 6, 6, 6, 6]
    assert sum(layer.grid_size**2 * len(layer.anchor_shapes) for layer in layers) == 1917


def test_the_lowest_layer_is_reduced_to_a_small_square_and_two_elongated_anchors():
    assert ssd.anchor_layers()[0].anchor_shapes == ((0.1, 1.0), (0.2, 2.0), (0.2, 0.5))


def test_layer_scales_grow_linearly_from_0_2_to_0_95_plus_one_interpolated_square():
    layers = ssd.anchor_layers()
    expected_scales = [0.2, 0.35, 0.5, 0.65, 0.8, 0.95]
    for i, layer in enumerate(layers[1:], start=1):
        shapes = layer.anchor_shapes
        assert [a for _, a in shapes] == [1.0, 2.0, 0.5, 3.0, 0.3333, 1.0]
        assert all(s == pytest.approx(expected_scales[i]) for s, _ in shapes[:5])
        next_scale = expected_scales[i + 1] if i + 1 < len(expected_scales) else 1.0
        assert shapes[5][0] == pytest.approx(math.sqrt(expected_scales[i] * next_scale))


def test_anchors_are_ordered_layer_then_row_then_column_then_shape():
    a = ssd.anchors()
    half_cell = 0.5 / 19
    # first cell of the 19x19 layer: the 0.1 square, then aspect 2 (wide) and aspect 0.5 (tall) at scale 0.2
    np.testing.assert_allclose(a[0], [half_cell, half_cell, 0.1, 0.1])
    np.testing.assert_allclose(a[1], [half_cell, half_cell, 0.2 / math.sqrt(2), 0.2 * math.sqrt(2)])
    np.testing.assert_allclose(a[2], [half_cell, half_cell, 0.2 * math.sqrt(2), 0.2 / math.sqrt(2)])
    np.testing.assert_allclose(a[3, :2], [half_cell, 3 * half_cell])  # next column, same row
    np.testing.assert_allclose(a[19 * 3, :2], [3 * half_cell, half_cell])  # next row
    # the single 1x1 cell closes the list with the interpolated square sqrt(0.95 * 1.0)
    side = math.sqrt(0.95)
    np.testing.assert_allclose(a[-1], [0.5, 0.5, side, side])


# ---------------------------------------------------------------------------------------------- decoding


def test_zero_encodings_decode_to_the_anchor_box_itself():
    anchors = ssd.anchors()
    boxes = ssd.decode_boxes(np.zeros((len(anchors), 4)), anchors)
    yc, xc, h, w = anchors.T
    np.testing.assert_allclose(boxes, np.stack([xc - w / 2, yc - h / 2, xc + w / 2, yc + h / 2], axis=1))


def test_a_known_encoding_decodes_to_the_hand_computed_box():
    anchor = np.array([[0.5, 0.4, 0.2, 0.1]])  # yc, xc, h, w
    encoding = np.array([[1.0, -2.0, 5.0 * math.log(2.0), 0.0]])  # ty, tx, th, tw
    # yc = 0.5 + 1/10 * 0.2 = 0.52; xc = 0.4 - 2/10 * 0.1 = 0.38; h = 0.2 * e^(ln 2) = 0.4; w = 0.1
    np.testing.assert_allclose(ssd.decode_boxes(encoding, anchor), [[0.33, 0.32, 0.43, 0.72]])


def test_decode_picks_the_best_class_but_never_the_background():
    anchors = np.array([[0.5, 0.5, 0.2, 0.2], [0.3, 0.3, 0.1, 0.1]])
    scores = np.array([[0.9, 0.1, 0.4, 0.2], [0.0, 0.3, 0.2, 0.7]])
    boxes, classes, best = ssd.decode(np.zeros((2, 4)), scores, anchors)
    assert boxes.shape == (2, 4)
    assert classes.tolist() == [2, 3]
    np.testing.assert_allclose(best, [0.4, 0.7])


def test_class_logits_become_scores_through_a_sigmoid_without_overflow():
    np.testing.assert_allclose(ssd.sigmoid(np.array([0.0, 2.0, -1000.0, 1000.0])), [0.5, 1 / (1 + math.exp(-2)), 0, 1])


# ---------------------------------------------------------------------------------------------- tiles


def test_four_tiles_of_60_percent_overlap_by_20_percent_and_cover_the_frame():
    windows = ssd.tile_windows(320, 240)
    assert windows[0] == (0, 0, 320, 240)
    assert sorted(windows[1:]) == [(0, 0, 192, 144), (0, 96, 192, 240), (128, 0, 320, 144), (128, 96, 320, 240)]
    assert ssd.tile_windows(320, 240, tiles=False) == [(0, 0, 320, 240)]


def test_a_tile_drops_boxes_at_its_inner_edges_but_keeps_those_at_the_image_border():
    window = (0, 96, 192, 240)  # bottom-left tile: inner edges at the top (y=96) and the right (x=192)
    boxes = np.array(
        [
            [50.0, 150.0, 80.0, 200.0],  # well inside: kept
            [0.0, 150.0, 40.0, 240.0],  # on the image's left and bottom border: kept
            [50.0, 96.0, 80.0, 150.0],  # cut by the top edge: dropped
            [150.0, 150.0, 191.0, 200.0],  # cut by the right edge (within the margin): dropped
        ]
    )
    kept, classes, scores = ssd._drop_cut_boxes(boxes, np.arange(4), np.ones(4), window, 320, 240)
    assert classes.tolist() == [0, 1]


# ---------------------------------------------------------------------------------------------- NMS


def test_nms_keeps_the_best_of_overlapping_boxes():
    boxes = [[0, 0, 10, 10], [1, 1, 11, 11], [0, 1, 10, 11]]
    assert nms(boxes, [0.6, 0.9, 0.3], iou_threshold=0.5).tolist() == [1]


def test_nms_keeps_disjoint_boxes_best_first():
    boxes = [[0, 0, 10, 10], [20, 20, 30, 30]]
    assert nms(boxes, [0.4, 0.8], iou_threshold=0.5).tolist() == [1, 0]


def test_nms_keeps_overlapping_boxes_below_the_iou_threshold():
    boxes = [[0, 0, 10, 10], [5, 0, 15, 10]]  # IoU = 50 / 150 = 1/3
    assert float(box_iou(boxes[0], [boxes[1]])[0]) == pytest.approx(1 / 3)
    assert sorted(nms(boxes, [0.5, 0.6], iou_threshold=0.5).tolist()) == [0, 1]
    assert nms(boxes, [0.5, 0.6], iou_threshold=0.3).tolist() == [1]


def test_nms_of_nothing_is_nothing():
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.5).tolist() == []


# ---------------------------------------------------------------------------------------------- detections and images


def test_a_detection_knows_its_size_centre_and_foot():
    d = Detection("Bottle", 0.5, (10.0, 20.0, 30.0, 80.0))
    assert (d.width_px, d.height_px) == (20.0, 60.0)
    assert d.centre_px == (20.0, 50.0)
    assert d.bottom_centre_px == (20.0, 80.0)
    assert d.contains((15, 79)) and not d.contains((35, 50))


@pytest.mark.parametrize(
    "image",
    [
        pytest.param([[[0, 0, 0]] * 32] * 32, id="a list, not an array"),
        pytest.param(np.zeros((32, 32, 3), np.float32), id="float pixels"),
        pytest.param(np.zeros((32, 32), np.uint8), id="grey, no channel axis"),
        pytest.param(np.zeros((32, 32, 4), np.uint8), id="four channels"),
        pytest.param(np.zeros((0, 32, 3), np.uint8), id="empty"),
        pytest.param(np.zeros((15, 320, 3), np.uint8), id="too few rows"),
        pytest.param(np.zeros((240, 8, 3), np.uint8), id="too few columns"),
    ],
)
def test_check_image_refuses_what_a_detector_cannot_take(image):
    with pytest.raises(InvalidImageError):
        check_image(image)


def test_invalid_image_errors_belong_to_the_package_family():
    assert issubclass(InvalidImageError, PepperGraspError)


def test_check_image_returns_a_contiguous_copy_of_a_strided_view():
    image = np.arange(40 * 64 * 3, dtype=np.uint8).reshape(40, 64, 3)[:, ::2]
    checked = check_image(image)
    assert checked.flags.c_contiguous
    np.testing.assert_array_equal(checked, image)


# ---------------------------------------------------------------------------------------------- model cache

MODEL_BYTES = b"TFL3 not really a model, but bytes with a known hash"
LABEL_BYTES = b"???\nBottle\nMug\n"


@pytest.fixture
def tmp_cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("PEPPER_GRASP_CACHE", str(root))
    return root


@pytest.fixture
def toy_spec(tmp_path, monkeypatch) -> ModelSpec:
    """A registered model whose 'archive' is a local .tgz: label map, then the model, in one member."""
    payload = LABEL_BYTES + MODEL_BYTES
    archive = tmp_path / "toy.tgz"
    with tarfile.open(archive, "w:gz") as tar:
        info = tarfile.TarInfo("package/assets.data")
        info.size = len(payload)
        tar.addfile(info, io.BytesIO(payload))
    spec = ModelSpec(
        name="toy",
        kind="detector",
        source_url=archive.as_uri(),
        member="package/assets.data",
        byte_range=(len(LABEL_BYTES), len(payload)),
        sha256=hashlib.sha256(MODEL_BYTES).hexdigest(),
        licence="Apache-2.0",
        size_bytes=len(MODEL_BYTES),
        description="test double",
        label_range=(0, len(LABEL_BYTES)),
    )
    monkeypatch.setitem(MODELS, "toy", spec)
    return spec


def test_the_default_detector_is_in_the_manifest_with_its_hash_and_licence():
    spec = MODELS["ssd-oidv4"]
    assert spec.kind == "detector" and spec.licence == "Apache-2.0"
    assert spec.source_url.startswith("https://registry.npmjs.org/@mediapipe/objectron/")
    assert spec.byte_range == (184, 9_987_912) and spec.size_bytes == 9_987_728
    assert spec.label_range == (0, 184)


def test_the_cache_file_is_named_after_the_model_and_its_hash(tmp_cache):
    spec = MODELS["ssd-oidv4"]
    assert cache_path(spec) == tmp_cache / "models" / "ssd-oidv4-d0a5255bf8c4.tflite"


def test_fetch_cuts_the_model_and_the_label_map_out_of_the_archive(tmp_cache, toy_spec):
    path = fetch("toy", progress=False)
    assert path == cache_path(toy_spec) and path.read_bytes() == MODEL_BYTES
    assert labels_path(toy_spec).read_bytes() == LABEL_BYTES
    assert load_label_map("toy") == ["???", "Bottle", "Mug"]


def test_a_cached_model_with_the_right_hash_is_served_without_downloading(tmp_cache, toy_spec, monkeypatch):
    fetch("toy", progress=False)

    def no_network(*args, **kwargs):
        raise AssertionError("fetch downloaded although the cache was good")

    monkeypatch.setattr(registry, "_download", no_network)
    assert fetch("toy", progress=False).read_bytes() == MODEL_BYTES
    assert registry.ensure("toy") == cache_path(toy_spec)


def test_a_corrupted_cached_model_is_detected_and_replaced(tmp_cache, toy_spec):
    fetch("toy", progress=False)
    cache_path(toy_spec).write_bytes(b"garbage")
    assert not registry.is_cached(toy_spec)
    assert registry.ensure("toy").read_bytes() == MODEL_BYTES


def test_a_wrong_hash_raises_model_hash_error_naming_both_and_leaves_no_file(tmp_cache, toy_spec, monkeypatch):
    bad = dataclasses.replace(toy_spec, sha256="0" * 64)
    monkeypatch.setitem(MODELS, "toy", bad)
    with pytest.raises(ModelHashError) as err:
        fetch("toy", progress=False)
    assert "0" * 64 in str(err.value) and toy_spec.sha256 in str(err.value)
    assert list((tmp_cache / "models").iterdir()) == []


def test_an_unknown_model_name_lists_the_known_ones():
    with pytest.raises(UnknownModelError, match="ssd-oidv4"):
        fetch("no-such-model")
    assert issubclass(UnknownModelError, PepperGraspError)


def test_a_failed_download_names_the_url_and_where_to_put_the_file_by_hand(tmp_cache, toy_spec, tmp_path, monkeypatch):
    missing = dataclasses.replace(toy_spec, source_url=(tmp_path / "gone.tgz").as_uri())
    monkeypatch.setitem(MODELS, "toy", missing)
    with pytest.raises(ModelFetchError) as err:
        fetch("toy", progress=False)
    assert missing.source_url in str(err.value) and str(cache_path(missing)) in str(err.value)


# ---------------------------------------------------------------------------------------------- the real model


@pytest.fixture(scope="session")
def real_model_path() -> Path:
    """The real weights in the default cache: downloaded at most once per machine."""
    pytest.importorskip("ai_edge_litert")
    try:
        return registry.ensure("ssd-oidv4")
    except ModelFetchError as exc:
        pytest.skip(f"model weights unavailable: {exc}")


@pytest.fixture(scope="session")
def detector(real_model_path) -> ssd.SsdMobilenetDetector:
    return ssd.SsdMobilenetDetector(real_model_path)


@pytest.fixture(scope="session")
def bottle_detector(real_model_path) -> ssd.SsdMobilenetDetector:
    return ssd.SsdMobilenetDetector(real_model_path, score_threshold=0.05, target_labels=["Bottle"])


@dataclasses.dataclass(frozen=True)
class RenderedScene:
    image_rgb: np.ndarray
    bottle_centre_px: np.ndarray | None  # None when the bottle is behind the camera
    bottle_box_xyxy_px: tuple[int, int, int, int] | None  # visible pixels of the bottle, None when unseen


def render_scene(trial: int, distance_m: float, facing_away: bool = False) -> RenderedScene:
    """Stand `distance_m` in front of the trial's bottle, look down at the table, grab one top-camera frame."""
    from backend.config import SimSettings
    from backend.geometry.transforms import apply, invert, planar_transform
    from robot_adapters.sim.scenario import generate_world, load_scenario
    from robot_adapters.sim.session import SimSession

    world = generate_world(load_scenario(), trial)
    bx, by, _ = world.target.position_m
    world = dataclasses.replace(world, robot_start=(bx - distance_m, by, 0.0))  # the table edge faces -x
    with SimSession(world, SimSettings(realtime_factor=0.0)) as sim:
        sim.adapter.connect()
        b = sim.truth.target_in_base()
        sim.adapter.move_to(0.0, 0.0, math.atan2(b[1], b[0]) + (math.pi if facing_away else 0.0))
        sim.adapter.interpolate_angles(["HeadYaw", "HeadPitch"], [0.0, 0.35], 0.5)
        sim.adapter.select_camera("top")
        frame = sim.adapter.camera_frame()
        x_m, y_m, yaw_rad = sim.truth.robot_pose()
        p_base = apply(invert(planar_transform(x_m, y_m, yaw_rad)), sim.truth.target_centre_world())
        p_camera = apply(invert(frame.T_base_camera), p_base)
        centre = frame.intrinsics.project(p_camera) if p_camera[2] > 0 else None
        _, _, body_ids = sim.truth.last_segmentation()
        ys, xs = np.nonzero(body_ids == sim.truth.target_body)
        box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1) if len(xs) else None
    return RenderedScene(frame.image_rgb, centre, box)


@needs_model
def test_the_real_model_has_the_documented_outputs_and_labels(detector):
    assert detector.labels[0] == "???" and len(detector.labels) == 24
    assert detector.labels[16] == "Bottle"
    encodings, logits = detector.raw_outputs([np.zeros((240, 320, 3), np.uint8)])
    assert encodings.shape == (1, 1917, 4) and logits.shape == (1, 1917, 24)


@needs_model
@pytest.mark.parametrize(("trial", "distance_m"), [(0, 0.5), (1, 0.7), (2, 0.9)])
def test_a_rendered_bottle_on_the_table_gets_a_tight_bottle_box(detector, trial, distance_m):
    scene = render_scene(trial, distance_m)
    assert scene.bottle_centre_px is not None and scene.bottle_box_xyxy_px is not None
    bottles = [d for d in detector.detect(scene.image_rgb) if d.label == "Bottle"]
    assert bottles, f"no Bottle above {detector.score_threshold} at {distance_m} m"
    best = bottles[0]
    assert best.contains(scene.bottle_centre_px)
    assert float(box_iou(best.box_xyxy_px, [scene.bottle_box_xyxy_px])[0]) > 0.6


@needs_model
def test_with_the_bottle_out_of_view_nothing_scores_as_a_bottle(bottle_detector):
    scene = render_scene(0, 0.7, facing_away=True)
    assert scene.bottle_box_xyxy_px is None
    assert all(d.score < 0.5 for d in bottle_detector.detect(scene.image_rgb))


@needs_model
def test_detect_checks_its_input(detector):
    with pytest.raises(InvalidImageError):
        detector.detect(np.zeros((240, 320), np.uint8))
