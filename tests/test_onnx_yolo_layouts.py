"""OnnxYoloDetector end to end on tiny ONNX graphs built here from torch (no ultralytics, no downloads).

Each graph is a torch module whose output is a fixed tensor in one of the two YOLO export layouts,
encoding known boxes, so every step of the detector runs for real: onnxruntime session and metadata,
letterbox, decoding, score and label filters, NMS, the letterbox undone. Boxes below are in the
network's 320 px input unless a name says otherwise.

The class names go into the graph as the `names` metadata a YOLO export carries ({0: 'person', ...}).
torch's legacy exporter only needs the `onnx` package to splice onnxscript functions into the model,
which these graphs do not use; without `onnx` that step is skipped, and the metadata is appended to
the serialised model directly.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import io
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from backend.errors import DetectorConfigError
from backend.perception import yolo
from backend.perception.detection import Detection

torch = pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

INPUT_PX = 320
COCO_CLASSES = 80
BOTTLE, CUP = yolo.COCO_BOTTLE_CLASS_ID, 41
NAMES = {i: f"class{i}" for i in range(COCO_CLASSES)} | {BOTTLE: "bottle", CUP: "cup"}
LABELS = [NAMES[i] for i in range(COCO_CLASSES)]
ANCHORS = 8  # v8 layout columns; not 6, which would read as the end-to-end layout by shape
END2END_ROWS = 300

BOX_A = (100.0, 120.0, 180.0, 260.0)  # the bottle
BOX_A_SHIFTED = (102.0, 118.0, 182.0, 258.0)  # a duplicate of it: IoU with BOX_A about 0.925
BOX_C = (280.0, 20.0, 330.0, 100.0)  # a cup reaching past the image (and the input) at the top right
BOX_DECOY = (10.0, 50.0, 40.0, 90.0)  # a low-score bottle

# Where the boxes land in images of these (height, width) sizes, clipped to the image.
FRAMES = {
    # scale 1, 40 px of grey above and below
    (240, 320): {"A": (100, 80, 180, 220), "A'": (102, 78, 182, 218), "C": (280, 0, 320, 60)},
    # scale 1/2
    (480, 640): {"A": (200, 160, 360, 440), "A'": (204, 156, 364, 436), "C": (560, 0, 640, 120)},
    # portrait: scale 4/3, 40 px of grey left and right
    (240, 180): {"A": (45, 90, 105, 195), "A'": (46.5, 88.5, 106.5, 193.5), "C": (180, 15, 180, 75)},
}
FRAME_HW = (240, 320)  # the frame of the tests that are not about the geometry: there image y = input y - 40
TOL_PX = 1e-3
TOL_SCORE = 1e-6  # scores pass through the graph as float32


# ---------------------------------------------------------------------------------- building graphs


class ConstantHead(torch.nn.Module):
    """Always the same output, tied to the image (times zero) so the image stays a real graph input."""

    def __init__(self, output: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("output", torch.from_numpy(np.ascontiguousarray(output, dtype=np.float32)))

    def forward(self, images):
        return self.output + 0.0 * images.sum()


class PixelProbe(torch.nn.Module):
    """End-to-end rows whose scores are input values: the top-left pixel's red, and the centre's R, G, B.

    Row i has class i: {0: 'corner', 1: 'red', 2: 'green', 3: 'blue'}.
    """

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("boxes", torch.tensor([BOX_A] * 4))
        self.register_buffer("classes", torch.arange(4.0)[:, None])

    def forward(self, images):
        c = INPUT_PX // 2
        values = torch.stack([images[0, 0, 0, 0], images[0, 0, c, c], images[0, 1, c, c], images[0, 2, c, c]])
        return torch.cat([self.boxes, values[:, None], self.classes], dim=1)[None]


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _length_delimited(field: int, payload: bytes) -> bytes:
    return _varint(field << 3 | 2) + _varint(len(payload)) + payload


def _metadata_props(metadata: dict[str, str]) -> bytes:
    """ModelProto.metadata_props entries (field 14; key is field 1, value field 2) in protobuf wire format.

    Protobuf messages merge when concatenated and a repeated field's entries append, so these bytes
    after a serialised model add the entries to its metadata.
    """
    return b"".join(
        _length_delimited(14, _length_delimited(1, key.encode()) + _length_delimited(2, value.encode()))
        for key, value in metadata.items()
    )


@contextlib.contextmanager
def _legacy_exporter() -> Iterator[None]:
    """torch's legacy ONNX exporter, able to run without the `onnx` package (see the module docstring)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation and tracer warnings
        if importlib.util.find_spec("onnx") is not None:
            yield
            return
        try:
            hooks = importlib.import_module("torch.onnx._internal.torchscript_exporter.onnx_proto_utils")
        except ImportError:
            hooks = None
        if not hasattr(hooks, "_add_onnxscript_fn"):
            pytest.skip(f"torch {torch.__version__} cannot export ONNX without the onnx package")
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(hooks, "_add_onnxscript_fn", lambda model_bytes, custom_opsets: model_bytes)
            yield


def _export(
    module: torch.nn.Module,
    path: Path,
    metadata: dict[str, str] | None = None,
    input_shape: tuple[int, ...] = (1, 3, INPUT_PX, INPUT_PX),
    dynamic: bool = False,
) -> Path:
    """The module as an ONNX graph at `path` (input "images", output "output0"), with this metadata."""
    buffer = io.BytesIO()
    with _legacy_exporter():
        torch.onnx.export(
            module.eval(),
            (torch.zeros(input_shape),),
            buffer,
            dynamo=False,
            input_names=["images"],
            output_names=["output0"],
            dynamic_axes={"images": {2: "height", 3: "width"}} if dynamic else None,
            opset_version=17,
        )
    path.write_bytes(buffer.getvalue() + _metadata_props(metadata or {}))
    return path


def _metadata(**extra: str) -> dict[str, str]:
    """Metadata as a YOLO detection export writes it: task, fixed input size, names as a dict's repr."""
    return {"task": "detect", "imgsz": f"[{INPUT_PX}, {INPUT_PX}]", "names": str(NAMES), **extra}


def _cxcywh(box: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    x0, y0, x1, y1 = box
    return (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0


def _v8_output() -> np.ndarray:
    """[1, 84, 8]: the bottle (0.9), its duplicate (0.8), the decoy (0.1), a cup on the bottle's box (0.6)."""
    out = np.zeros((1, yolo.BOX_VALUES + COCO_CLASSES, ANCHORS), dtype=np.float32)
    for anchor, (box, cls, score) in enumerate(
        [(BOX_A, BOTTLE, 0.9), (BOX_A_SHIFTED, BOTTLE, 0.8), (BOX_DECOY, BOTTLE, 0.1), (BOX_A, CUP, 0.6)]
    ):
        out[0, : yolo.BOX_VALUES, anchor] = _cxcywh(box)
        out[0, yolo.BOX_VALUES + cls, anchor] = score
        out[0, yolo.BOX_VALUES + (cls + 1) % COCO_CLASSES, anchor] = score / 3  # a weaker second class
    return out


def _end2end_output() -> np.ndarray:
    """[1, 300, 6]: the bottle (0.9), its duplicate (0.8, kept: the model has done NMS), the cup (0.7), the decoy."""
    out = np.zeros((1, END2END_ROWS, 6), dtype=np.float32)
    rows = [(BOX_A, 0.9, BOTTLE), (BOX_A_SHIFTED, 0.8, BOTTLE), (BOX_C, 0.7, CUP), (BOX_DECOY, 0.1, BOTTLE)]
    for i, (box, score, cls) in enumerate(rows):
        out[0, i] = (*box, score, cls)
    return out  # the other rows: class 0 with score 0


@pytest.fixture(scope="module")
def graphs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("onnx-yolo")
    v8, e2e = _v8_output(), _end2end_output()
    return {
        "v8": _export(ConstantHead(v8), folder / "v8.onnx", _metadata()),
        "v10": _export(ConstantHead(e2e), folder / "v10.onnx", _metadata(end2end="True")),
        "v10-by-shape": _export(ConstantHead(e2e), folder / "v10-by-shape.onnx", _metadata()),
        "probe": _export(
            PixelProbe(), folder / "probe.onnx", _metadata(names="{0: 'corner', 1: 'red', 2: 'green', 3: 'blue'}")
        ),
        "dynamic": _export(
            ConstantHead(v8), folder / "dynamic.onnx", _metadata(imgsz="[256, 256]", dynamic="True"), dynamic=True
        ),
        "no-names": _export(ConstantHead(v8), folder / "no-names.onnx", {"task": "detect"}),
        "bad-names": _export(ConstantHead(v8), folder / "bad-names.onnx", _metadata(names="{0: 'bottle'")),
        "segment": _export(ConstantHead(v8), folder / "segment.onnx", _metadata(task="segment")),
        "3-classes": _export(ConstantHead(v8[:, :7]), folder / "3-classes.onnx", _metadata()),
        "4d-output": _export(ConstantHead(v8[..., None]), folder / "4d-output.onnx", _metadata()),
        "3d-input": _export(
            ConstantHead(v8), folder / "3d-input.onnx", _metadata(), input_shape=(1, 3, INPUT_PX * INPUT_PX)
        ),
    }


def _image(hw: tuple[int, int] = FRAME_HW, rgb: tuple[int, int, int] = (90, 120, 60)) -> np.ndarray:
    return np.full((*hw, 3), rgb, dtype=np.uint8)


def _seen(detections: list[Detection]) -> list[tuple[str, float, tuple[float, ...]]]:
    return [(d.label, d.score, d.box_xyxy_px) for d in detections]


def _assert_detections(detections: list[Detection], expected: list[tuple[str, float, tuple[float, ...]]]) -> None:
    assert [d.label for d in detections] == [label for label, _, _ in expected], _seen(detections)
    for d, (_, score, box) in zip(detections, expected, strict=True):
        assert isinstance(d.score, float) and d.score == pytest.approx(score, abs=TOL_SCORE)
        np.testing.assert_allclose(d.box_xyxy_px, box, atol=TOL_PX)


def _in_frame(box: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """An input box in FRAME_HW pixels (scale 1, 40 px of grey above)."""
    x0, y0, x1, y1 = box
    return x0, y0 - 40, x1, y1 - 40


# ------------------------------------------------------------------------------------------ v8 layout


@pytest.mark.parametrize("hw", list(FRAMES))
def test_a_v8_export_gives_the_known_boxes_labels_and_scores_in_image_pixels(graphs, hw):
    detector = yolo.OnnxYoloDetector(graphs["v8"])
    assert detector.input_hw_px == (INPUT_PX, INPUT_PX) and detector.end2end is None
    assert detector.labels == LABELS and detector.labels[BOTTLE] == "bottle"
    # The duplicate merges into the bottle; the cup on the same box is another class and stays; the decoy is cut.
    _assert_detections(detector.detect(_image(hw)), [("bottle", 0.9, FRAMES[hw]["A"]), ("cup", 0.6, FRAMES[hw]["A"])])


def test_the_score_threshold_cuts_the_low_score_decoy(graphs):
    expected_decoy = ("bottle", 0.1, _in_frame(BOX_DECOY))
    detections = yolo.OnnxYoloDetector(graphs["v8"], score_threshold=0.05).detect(_image())
    assert [d.score for d in detections] == pytest.approx([0.9, 0.6, 0.1], abs=TOL_SCORE)
    _assert_detections(detections[-1:], [expected_decoy])
    assert len(yolo.OnnxYoloDetector(graphs["v8"], score_threshold=0.1).detect(_image())) == 3  # the bound is kept
    assert len(yolo.OnnxYoloDetector(graphs["v8"], score_threshold=0.61).detect(_image())) == 1


def test_v8_duplicates_are_merged_by_nms_and_kept_when_the_iou_threshold_allows(graphs):
    image = _image()
    merged = yolo.OnnxYoloDetector(graphs["v8"], target_labels=["bottle"]).detect(image)
    _assert_detections(merged, [("bottle", 0.9, _in_frame(BOX_A))])
    both = yolo.OnnxYoloDetector(graphs["v8"], iou_threshold=0.95, target_labels=["bottle"]).detect(image)
    _assert_detections(both, [("bottle", 0.9, _in_frame(BOX_A)), ("bottle", 0.8, _in_frame(BOX_A_SHIFTED))])


def test_target_labels_keep_only_those_classes(graphs):
    image = _image()
    bottles = yolo.OnnxYoloDetector(graphs["v8"], target_labels=["bottle"]).detect(image)
    _assert_detections(bottles, [("bottle", 0.9, _in_frame(BOX_A))])
    cups = yolo.OnnxYoloDetector(graphs["v8"], target_labels=["cup"]).detect(image)
    _assert_detections(cups, [("cup", 0.6, _in_frame(BOX_A))])
    # Each anchor takes its best allowed class: the bottle anchors' second class (40) at a third of their score.
    seconds = yolo.OnnxYoloDetector(graphs["v8"], score_threshold=0.2, target_labels=["class40"]).detect(image)
    _assert_detections(seconds, [("class40", 0.3, _in_frame(BOX_A))])
    assert yolo.OnnxYoloDetector(graphs["v8"], target_labels=["class7"]).detect(image) == []
    with pytest.raises(DetectorConfigError, match=r"unknown labels \['bottel'\]"):
        yolo.OnnxYoloDetector(graphs["v8"], target_labels=["bottel"])


# ------------------------------------------------------------------------------------ end-to-end layout


@pytest.mark.parametrize("hw", list(FRAMES))
@pytest.mark.parametrize("graph", ["v10", "v10-by-shape"])
def test_an_end2end_export_gives_its_rows_without_further_nms(graphs, graph, hw):
    detector = yolo.OnnxYoloDetector(graphs[graph])
    assert detector.end2end is (True if graph == "v10" else None)  # by the metadata, or else by the shape
    _assert_detections(
        detector.detect(_image(hw)),
        [("bottle", 0.9, FRAMES[hw]["A"]), ("bottle", 0.8, FRAMES[hw]["A'"]), ("cup", 0.7, FRAMES[hw]["C"])],
    )


def test_end2end_rows_are_filtered_by_score_and_label(graphs):
    image = _image()
    low = yolo.OnnxYoloDetector(graphs["v10"], score_threshold=0.05).detect(image)
    assert [d.label for d in low] == ["bottle", "bottle", "cup", "bottle"]
    assert [d.score for d in low] == pytest.approx([0.9, 0.8, 0.7, 0.1], abs=TOL_SCORE)
    np.testing.assert_allclose(low[-1].box_xyxy_px, _in_frame(BOX_DECOY), atol=TOL_PX)
    cups = yolo.OnnxYoloDetector(graphs["v10"], target_labels=["cup"], score_threshold=0.05).detect(image)
    _assert_detections(cups, [("cup", 0.7, FRAMES[FRAME_HW]["C"])])
    assert yolo.OnnxYoloDetector(graphs["v10"], score_threshold=0.95).detect(image) == []


# ----------------------------------------------------------------------------- what the network is fed


@pytest.mark.parametrize("hw", list(FRAMES))
def test_the_network_gets_the_letterboxed_rgb_image_scaled_to_0_1(graphs, hw):
    detector = yolo.OnnxYoloDetector(graphs["probe"], score_threshold=0.01)
    scores = {d.label: d.score for d in detector.detect(_image(hw, rgb=(200, 100, 50)))}
    # The input's top-left pixel lies in the grey border for all three shapes; its centre in the image.
    expected = {"corner": yolo.LETTERBOX_FILL / 255, "red": 200 / 255, "green": 100 / 255, "blue": 50 / 255}
    assert scores == pytest.approx(expected, abs=TOL_SCORE)


def test_a_dynamic_export_takes_its_input_size_from_the_metadata_or_imgsz(graphs):
    detector = yolo.OnnxYoloDetector(graphs["dynamic"], target_labels=["bottle"])
    assert detector.input_hw_px == (256, 256)
    # 320 x 240 into 256 px: scale 0.8, 32 px of grey above; the box's bottom is clipped to the image.
    _assert_detections(detector.detect(_image()), [("bottle", 0.9, (125, 110, 225, 240))])
    assert yolo.OnnxYoloDetector(graphs["dynamic"], imgsz=(224, 288)).input_hw_px == (224, 288)
    assert yolo.OnnxYoloDetector(graphs["dynamic"], imgsz=(224, 288)).raw_output(_image()).shape == (1, 84, ANCHORS)


def test_a_fixed_export_refuses_another_input_size(graphs):
    with pytest.raises(DetectorConfigError, match=r"fixed \(320, 320\) input"):
        yolo.OnnxYoloDetector(graphs["v8"], imgsz=640)
    assert yolo.OnnxYoloDetector(graphs["v8"], imgsz=INPUT_PX).input_hw_px == (INPUT_PX, INPUT_PX)


# -------------------------------------------------------------------------------------- labels, errors


def test_without_names_metadata_the_labels_must_be_given(graphs):
    with pytest.raises(DetectorConfigError, match="no 'names' metadata: pass labels"):
        yolo.OnnxYoloDetector(graphs["no-names"])
    detector = yolo.OnnxYoloDetector(graphs["no-names"], labels=LABELS, target_labels=["bottle"])
    _assert_detections(detector.detect(_image()), [("bottle", 0.9, _in_frame(BOX_A))])
    renamed = [*LABELS[:BOTTLE], "flask", *LABELS[BOTTLE + 1 :]]  # given labels replace the metadata's
    assert [d.label for d in yolo.OnnxYoloDetector(graphs["v8"], labels=renamed).detect(_image())] == ["flask", "cup"]
    with pytest.raises(DetectorConfigError, match=r"5 labels for an output \[1, 84, 8\] with 80 classes"):
        yolo.OnnxYoloDetector(graphs["v8"], labels=LABELS[:5])


def test_metadata_that_does_not_fit_is_refused(graphs):
    with pytest.raises(DetectorConfigError, match="unreadable 'names' metadata"):
        yolo.OnnxYoloDetector(graphs["bad-names"])
    with pytest.raises(DetectorConfigError, match="'segment' export, not a detector"):
        yolo.OnnxYoloDetector(graphs["segment"])
    with pytest.raises(DetectorConfigError, match=r"80 labels for an output \[1, 7, 8\] with 3 classes"):
        yolo.OnnxYoloDetector(graphs["3-classes"])


def test_a_wrong_shaped_output_or_input_is_a_config_error(graphs):
    detector = yolo.OnnxYoloDetector(graphs["4d-output"])  # its shape is only checked once it runs
    with pytest.raises(DetectorConfigError, match=r"\[1, 4 \+ nc, N\] or \[1, N, 6\], not \[1, 84, 8, 1\]"):
        detector.detect(_image())
    with pytest.raises(DetectorConfigError, match=r"not a YOLO detection export.*one \[1, 3, H, W\] image"):
        yolo.OnnxYoloDetector(graphs["3d-input"])


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_a_corrupt_onnx_file_is_a_config_error(graphs, tmp_path, damage):
    model = graphs["v8"].read_bytes()
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(
        {"garbage": b"\x08\x07not a model" * 20, "truncated": model[: len(model) // 2], "empty": b""}[damage]
    )
    with pytest.raises(DetectorConfigError, match=r"broken\.onnx is not a loadable ONNX model"):
        yolo.OnnxYoloDetector(broken)
