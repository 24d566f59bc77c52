"""YOLO detectors (ultralytics YOLOv8 / YOLOv10 / YOLO11 and their ONNX exports) from a local model file.

Two ways to run the same network, both `Detector`s:

- `YoloDetector`: ultralytics loads and runs the model (a `.pt` checkpoint through PyTorch, an `.onnx`
  export through onnxruntime) and does the letterbox, NMS and box rescaling with its own functions.
  It drives those pieces directly rather than through `YOLO.predict`, whose predictor imports
  torchvision on every first call and is not thread-safe.
- `OnnxYoloDetector`: an ONNX export with onnxruntime and numpy only (no torch, no ultralytics at run
  time): letterbox, decoding of the export's output, letterbox undone, per-class NMS.

Output layouts of an ultralytics detection export (the decoder tells them apart by shape):

- YOLOv8 / YOLO11 (and v10 exported with NMS outside the graph): [1, 4 + nc, N], one column per anchor:
  box centre x, centre y, width, height in input pixels, then the nc class scores (already sigmoid).
- End-to-end (YOLOv10 with `nms=False`, YOLO26): [1, N, 6], one row per detection:
  x_min, y_min, x_max, y_max in input pixels, score, class id. The model has done its own NMS.

Boxes are corner-based in input pixels, as `Detection` wants them once the letterbox is undone.

Model files are never fetched here. ultralytics and its pretrained weights are AGPL-3.0: get a file on
a machine with internet (`pip install ultralytics`, then `yolo export model=yolo11n.pt format=onnx
imgsz=320`, which downloads yolo11n.pt first), and copy the .pt or .onnx next to the robot's code.
"""

from __future__ import annotations

import ast
import os
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.errors import DetectorConfigError
from backend.perception.detection import Detection, check_image, nms
from backend.util.images import resize

DEFAULT_INPUT_SIZE_PX = 320  # network input side; a multiple of YOLO's 32 px stride
LETTERBOX_FILL = 114  # grey of the letterbox borders, as in training
MAX_DETECTIONS = 300  # kept after NMS, best first
MAX_NMS_CANDIDATES = 30_000  # highest-scoring boxes that enter NMS
BOX_VALUES = 4
END2END_COLUMNS = 6  # x_min, y_min, x_max, y_max, score, class
MAX_DEFAULT_THREADS = 4  # default onnxruntime CPU threads: the core count, capped here
COCO_BOTTLE_CLASS_ID = 39
ML_EXTRA_HINT = "pip install -e '.[ml]'"
MODEL_FILE_HINT = (
    "ultralytics and its pretrained weights are AGPL-3.0; get a model file on a machine with internet "
    "(pip install ultralytics; yolo export model=yolo11n.pt format=onnx imgsz=320 downloads yolo11n.pt "
    "and writes yolo11n.onnx) and pass its local path"
)
# Offline by default: a robot must never download weights or packages at run time.
ULTRALYTICS_OFFLINE_ENV = {"YOLO_OFFLINE": "1", "YOLO_AUTOINSTALL": "False"}


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the network input: input = image * scale + pad (per axis)."""

    scale_x: float
    scale_y: float
    pad_x_px: int
    pad_y_px: int
    resized_wh_px: tuple[int, int]  # the image's size inside the input

    def to_image(self, boxes_xyxy_input_px: np.ndarray, width_px: int, height_px: int) -> NDArray[np.float64]:
        """(N, 4) xyxy boxes in input pixels -> the same boxes in image pixels, clipped to the image."""
        boxes = np.asarray(boxes_xyxy_input_px, dtype=float).reshape(-1, BOX_VALUES)
        pad = np.array([self.pad_x_px, self.pad_y_px, self.pad_x_px, self.pad_y_px], dtype=float)
        scale = np.array([self.scale_x, self.scale_y, self.scale_x, self.scale_y])
        out = (boxes - pad) / scale
        return np.clip(out, 0.0, [width_px, height_px, width_px, height_px])


def letterbox_geometry(image_hw_px: tuple[int, int], input_hw_px: tuple[int, int]) -> Letterbox:
    """Where an image of this size lands in the input: scaled by min(h / H, w / W), centred.

    The padding is split evenly, the odd pixel going to the bottom or right, as ultralytics does.
    """
    height, width = image_hw_px
    in_h, in_w = input_hw_px
    ratio = min(in_h / height, in_w / width)
    new_w, new_h = max(round(width * ratio), 1), max(round(height * ratio), 1)
    left = round((in_w - new_w) / 2 - 0.1)
    top = round((in_h - new_h) / 2 - 0.1)
    return Letterbox(new_w / width, new_h / height, left, top, (new_w, new_h))


def letterbox(
    image_rgb: np.ndarray, input_hw_px: tuple[int, int], fill: int = LETTERBOX_FILL
) -> tuple[NDArray[np.float32], Letterbox]:
    """(H, W, 3) uint8 -> (1, 3, h, w) float32 in [0, 1], aspect kept, on a grey canvas (bilinear resize)."""
    box = letterbox_geometry(image_rgb.shape[:2], input_hw_px)
    new_w, new_h = box.resized_wh_px
    if (new_w, new_h) != (image_rgb.shape[1], image_rgb.shape[0]):
        image_rgb = resize(image_rgb, (new_w, new_h))
    canvas = np.full((*input_hw_px, 3), fill, dtype=np.uint8)
    canvas[box.pad_y_px : box.pad_y_px + new_h, box.pad_x_px : box.pad_x_px + new_w] = image_rgb
    blob = canvas.transpose(2, 0, 1)[None].astype(np.float32) / np.float32(255.0)
    return np.ascontiguousarray(blob), box


def is_end2end_layout(shape: Sequence[int], end2end: bool | None = None) -> bool:
    """Whether an output of this shape is the end-to-end [1, N, 6] layout rather than [1, 4 + nc, N].

    `end2end` (from the export's metadata) decides when given; otherwise the shape does: a [1, 4 + nc, N]
    output has far more anchors N than rows, so a last axis of 6 means six values per detection.
    """
    dims = tuple(int(d) for d in shape)
    if len(dims) not in (2, 3):
        raise DetectorConfigError(f"a YOLO detection output has shape [1, 4 + nc, N] or [1, N, 6], not {list(dims)}")
    if end2end is not None:
        return bool(end2end)
    return dims[-1] == END2END_COLUMNS and dims[-2] != END2END_COLUMNS


def decode_v8(output: np.ndarray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """[1, 4 + nc, N] (or [4 + nc, N]) -> (N, 4) xyxy boxes in input pixels and (N, nc) class scores."""
    out = np.asarray(output, dtype=float)
    out = out[0] if out.ndim == 3 else out
    if out.ndim != 2 or out.shape[0] <= BOX_VALUES:
        raise DetectorConfigError(f"a YOLOv8-layout output has shape [1, 4 + nc, N], not {list(np.shape(output))}")
    cx, cy, w, h = out[:BOX_VALUES]
    boxes = np.stack([cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h], axis=-1)
    return boxes, out[BOX_VALUES:].T


def decode_end2end(output: np.ndarray) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """[1, N, 6] (or [N, 6]) -> (N, 4) xyxy boxes in input pixels, (N,) scores, (N,) class ids."""
    out = np.asarray(output, dtype=float)
    out = out[0] if out.ndim == 3 else out
    if out.ndim != 2 or out.shape[1] != END2END_COLUMNS:
        raise DetectorConfigError(f"an end-to-end output has shape [1, N, 6], not {list(np.shape(output))}")
    return out[:, :BOX_VALUES], out[:, 4], np.rint(out[:, 5]).astype(np.intp)


def postprocess(
    output: np.ndarray,
    score_threshold: float,
    iou_threshold: float,
    class_mask: np.ndarray | None = None,
    max_detections: int = MAX_DETECTIONS,
    end2end: bool | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """A raw detection output -> (boxes (K, 4) xyxy input px, scores (K,), classes (K,)), best first.

    YOLOv8 layout: each anchor takes its best class among those `class_mask` allows, those scoring at
    least `score_threshold` go through per-class NMS. End-to-end layout: rows of allowed classes above
    the threshold, no further NMS (the model has done it).
    """
    if is_end2end_layout(np.shape(output), end2end):
        boxes, scores, classes = decode_end2end(output)
        keep = scores >= score_threshold
        if class_mask is not None:
            known = (classes >= 0) & (classes < len(class_mask))
            keep &= known & np.asarray(class_mask, dtype=bool)[np.clip(classes, 0, len(class_mask) - 1)]
        boxes, scores, classes = boxes[keep], scores[keep], classes[keep]
        order = np.argsort(-scores, kind="stable")[:max_detections]
        return boxes[order], scores[order], classes[order]

    boxes, class_scores = decode_v8(output)
    allowed = np.arange(class_scores.shape[1])
    if class_mask is not None:
        mask = np.asarray(class_mask, dtype=bool)
        if len(mask) != class_scores.shape[1]:
            raise DetectorConfigError(f"a class mask of {len(mask)} for an output with {class_scores.shape[1]} classes")
        allowed = np.flatnonzero(mask)
    if allowed.size == 0 or boxes.shape[0] == 0:
        return np.zeros((0, BOX_VALUES)), np.zeros(0), np.zeros(0, dtype=np.intp)
    sub = class_scores[:, allowed]
    best = np.argmax(sub, axis=1)
    scores = sub[np.arange(len(sub)), best]
    classes = allowed[best]
    keep = np.flatnonzero(scores >= score_threshold)
    keep = keep[np.argsort(-scores[keep], kind="stable")[:MAX_NMS_CANDIDATES]]
    boxes, scores, classes = boxes[keep], scores[keep], classes[keep]
    kept = []
    for cls in np.unique(classes):
        idx = np.flatnonzero(classes == cls)
        kept.append(idx[nms(boxes[idx], scores[idx], iou_threshold)])
    kept_idx = np.concatenate(kept) if kept else np.zeros(0, dtype=np.intp)
    kept_idx = kept_idx[np.argsort(-scores[kept_idx], kind="stable")[:max_detections]]
    return boxes[kept_idx], scores[kept_idx], classes[kept_idx]


def parse_names(value: object) -> list[str]:
    """Class names as ultralytics stores them ({0: 'person', ...}, as a dict or its repr) -> a list by id."""
    names = ast.literal_eval(value) if isinstance(value, str) else value
    if isinstance(names, dict):
        try:
            by_id = {int(k): str(v) for k, v in names.items()}
        except (TypeError, ValueError):
            raise DetectorConfigError(f"class names must be keyed by class id, got keys {list(names)[:5]}") from None
        if not by_id:
            return []
        return [by_id.get(i, str(i)) for i in range(max(by_id) + 1)]
    if isinstance(names, (list, tuple)):
        return [str(v) for v in names]
    raise DetectorConfigError(f"class names must be a dict or list, got {type(names).__name__}")


def class_mask(labels: Sequence[str], target_labels: Iterable[str] | None) -> NDArray[np.bool_] | None:
    """Which class ids `target_labels` keeps (None: all), or DetectorConfigError for an unknown label."""
    if target_labels is None:
        return None
    wanted = set(target_labels)
    unknown = wanted - set(labels)
    if unknown:
        shown = labels if len(labels) <= 100 else [*labels[:100], "..."]
        raise DetectorConfigError(f"unknown labels {sorted(unknown)}; the model knows {shown}")
    return np.array([label in wanted for label in labels], dtype=bool)


def _check_model_file(model_path: str | Path, suffixes: tuple[str, ...]) -> Path:
    path = Path(model_path).expanduser()
    if not path.is_file():
        what = "is a folder, not a model file" if path.is_dir() else "does not exist"
        raise DetectorConfigError(f"YOLO model {path} {what}: {MODEL_FILE_HINT}")
    if path.suffix.lower() not in suffixes:
        raise DetectorConfigError(
            f"YOLO model {path} has type {path.suffix or '(none)'!r}; expected {' or '.join(suffixes)}"
        )
    return path


def _detections(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, labels: Sequence[str]) -> list[Detection]:
    out = []
    for box, score, cls in zip(boxes, scores, classes, strict=True):
        label = labels[cls] if 0 <= cls < len(labels) else str(int(cls))
        out.append(Detection(label, float(np.clip(score, 0.0, 1.0)), tuple(float(v) for v in box)))
    return out


def _input_hw(imgsz: int | Sequence[int]) -> tuple[int, int]:
    hw = (int(imgsz), int(imgsz)) if np.isscalar(imgsz) else tuple(int(v) for v in imgsz)
    if len(hw) != 2 or min(hw) <= 0:
        raise DetectorConfigError(f"imgsz must be a positive side or (height, width), got {imgsz}")
    return hw  # type: ignore[return-value]


def _check_thresholds(score_threshold: float, iou_threshold: float) -> None:
    for name, value in (("score_threshold", score_threshold), ("iou_threshold", iou_threshold)):
        if not 0.0 <= value <= 1.0:
            raise DetectorConfigError(f"{name} must lie in [0, 1], got {value}")


def _import_ultralytics() -> Any:
    for key, value in ULTRALYTICS_OFFLINE_ENV.items():
        os.environ.setdefault(key, value)
    try:
        import torch
        from ultralytics.data.augment import LetterBox
        from ultralytics.nn.autobackend import AutoBackend
        from ultralytics.utils.ops import scale_boxes

        try:
            from ultralytics.utils.nms import non_max_suppression
        except ImportError:  # ultralytics < 8.3.150 kept it in ops
            from ultralytics.utils.ops import non_max_suppression
    except ImportError as exc:
        raise ImportError(f"YoloDetector needs torch and ultralytics ({exc}): {ML_EXTRA_HINT}") from exc
    return torch, AutoBackend, LetterBox, non_max_suppression, scale_boxes


class YoloDetector:
    """An ultralytics YOLO model (.pt or .onnx) run by ultralytics: its letterbox, network and NMS.

    Labels are the model's `names` (COCO checkpoints: "bottle" is class 39) unless `labels` replaces
    them; `target_labels` keeps only those classes (each box takes its best class among them).
    """

    name = "yolo-ultralytics"

    def __init__(
        self,
        model_path: str | Path,
        score_threshold: float = 0.3,
        iou_threshold: float = 0.5,
        target_labels: Iterable[str] | None = None,
        labels: Sequence[str] | None = None,
        imgsz: int | Sequence[int] = DEFAULT_INPUT_SIZE_PX,
        max_detections: int = MAX_DETECTIONS,
        device: str | None = None,
    ) -> None:
        _check_thresholds(score_threshold, iou_threshold)
        self.model_path = _check_model_file(model_path, (".pt", ".onnx"))
        torch, AutoBackend, LetterBox, self._nms, self._scale_boxes = _import_ultralytics()
        self._torch = torch
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_detections = int(max_detections)
        self.input_hw_px = _input_hw(imgsz)
        is_pt = self.model_path.suffix.lower() == ".pt"
        if device is None:  # onnxruntime's GPU provider needs onnxruntime-gpu: .onnx stays on the CPU unless asked
            device = "cuda:0" if is_pt and torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        try:
            self._backend = AutoBackend(str(self.model_path), device=self.device, fp16=False, fuse=True, verbose=False)
        except ImportError as exc:
            raise ImportError(f"YoloDetector cannot run {self.model_path.name} ({exc}): {ML_EXTRA_HINT}") from exc
        except Exception as exc:
            raise DetectorConfigError(
                f"{self.model_path} could not be loaded as an ultralytics YOLO model ({type(exc).__name__}: {exc}); "
                f"{MODEL_FILE_HINT}"
            ) from exc
        if getattr(self._backend, "task", "detect") not in (None, "detect"):
            raise DetectorConfigError(f"{self.model_path} is a {self._backend.task!r} model, not a detector")
        meta = getattr(self._backend, "metadata", None) or {}
        export_hw = meta.get("imgsz")
        dynamic = meta.get("dynamic") or (meta.get("args") or {}).get("dynamic")
        if not is_pt and export_hw and not dynamic and tuple(int(v) for v in export_hw) != self.input_hw_px:
            raise DetectorConfigError(
                f"{self.model_path} takes a fixed {tuple(export_hw)} input; imgsz {imgsz} does not fit it "
                f"(pass imgsz={int(export_hw[0])}, or re-export with that imgsz)"
            )
        model_labels = parse_names(self._backend.names)
        self.labels = list(labels) if labels is not None else model_labels
        if len(self.labels) != len(model_labels):
            raise DetectorConfigError(f"{len(self.labels)} labels for a model with {len(model_labels)} classes")
        self._mask = class_mask(self.labels, target_labels)
        stride = int(max(np.ravel(np.asarray(getattr(self._backend, "stride", 32), dtype=float))))
        if any(side % stride for side in self.input_hw_px):
            raise DetectorConfigError(f"imgsz {self.input_hw_px} must be a multiple of the model's {stride} px stride")
        # Always the full square (auto=False): the same input for a .pt and its fixed-shape .onnx export.
        self._letterbox = LetterBox(new_shape=self.input_hw_px, auto=False, stride=stride)
        self._lock = threading.Lock()

    def raw_output(self, image_rgb: np.ndarray) -> NDArray[np.float32]:
        """The network's raw output for one image, letterboxed by ultralytics to `input_hw_px`."""
        torch = self._torch
        image = check_image(image_rgb)
        boxed = self._letterbox(image=image)  # (h, w, 3) uint8, RGB kept as given
        x = torch.from_numpy(np.ascontiguousarray(boxed.transpose(2, 0, 1)))[None].to(self.device).float() / 255.0
        with self._lock, torch.inference_mode():
            y = self._backend(x)
        y = y[0] if isinstance(y, (list, tuple)) else y
        return y.float().cpu().numpy()

    def detections_from_output(self, output: np.ndarray, image_hw_px: tuple[int, int]) -> list[Detection]:
        """A raw output -> detections in the pixels of an (H, W) image: ultralytics' NMS and box scaling."""
        torch = self._torch
        pred = torch.from_numpy(np.array(output, dtype=np.float32))
        if pred.ndim == 2:
            pred = pred[None]
        end2end = is_end2end_layout(pred.shape)
        if self._mask is not None:
            mask = torch.from_numpy(self._mask)
            if end2end:
                cls = pred[..., 5].round().long().clamp(0, len(mask) - 1)
                pred[..., 4] = torch.where(mask[cls], pred[..., 4], torch.zeros_like(pred[..., 4]))
            else:
                pred[:, BOX_VALUES:][:, ~mask] = 0.0
        kept = self._nms(
            pred,
            conf_thres=self.score_threshold,
            iou_thres=self.iou_threshold,
            max_det=self.max_detections,
            nc=0 if end2end else len(self.labels),
        )[0]
        if kept.shape[0] == 0:
            return []
        boxes = self._scale_boxes(self.input_hw_px, kept[:, :BOX_VALUES].clone(), tuple(image_hw_px)).numpy()
        scores = kept[:, 4].numpy()
        order = np.argsort(-scores, kind="stable")
        return _detections(boxes[order], scores[order], kept[:, 5].round().long().numpy()[order], self.labels)

    def detect(self, image_rgb: np.ndarray) -> list[Detection]:
        """Detections above the score threshold in full-image pixels, best first."""
        image = check_image(image_rgb)
        return self.detections_from_output(self.raw_output(image), image.shape[:2])


def _import_onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError as exc:
        raise ImportError(f"OnnxYoloDetector needs onnxruntime ({exc}): {ML_EXTRA_HINT}") from exc
    return onnxruntime


class OnnxYoloDetector:
    """A YOLO ONNX export run with onnxruntime and numpy: letterbox, decode, per-class NMS.

    Labels come from the export's `names` metadata (ultralytics writes it) unless `labels` is given.
    The input size is the graph's when it is fixed; `imgsz` sets it for a dynamic-shape export (default:
    the `imgsz` metadata, else 320 px).
    """

    name = "yolo-onnx"

    def __init__(
        self,
        model_path: str | Path,
        score_threshold: float = 0.3,
        iou_threshold: float = 0.5,
        target_labels: Iterable[str] | None = None,
        labels: Sequence[str] | None = None,
        imgsz: int | Sequence[int] | None = None,
        max_detections: int = MAX_DETECTIONS,
        num_threads: int | None = None,
        providers: Sequence[str] | None = None,
    ) -> None:
        _check_thresholds(score_threshold, iou_threshold)
        self.model_path = _check_model_file(model_path, (".onnx",))
        ort = _import_onnxruntime()
        self.score_threshold = float(score_threshold)
        self.iou_threshold = float(iou_threshold)
        self.max_detections = int(max_detections)
        options = ort.SessionOptions()
        options.intra_op_num_threads = num_threads or min(os.cpu_count() or 1, MAX_DEFAULT_THREADS)
        options.log_severity_level = 3  # errors only
        if providers is None:
            available = ort.get_available_providers()
            providers = [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]
        try:
            self._session = ort.InferenceSession(str(self.model_path), options, providers=list(providers))
        except Exception as exc:  # onnxruntime raises its own InvalidProtobuf / Fail / NoSuchFile types
            raise DetectorConfigError(
                f"{self.model_path} is not a loadable ONNX model ({type(exc).__name__}: {exc}); {MODEL_FILE_HINT}"
            ) from exc
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            raise DetectorConfigError(
                f"{self.model_path} is not a YOLO detection export: inputs "
                f"{[(i.name, i.shape) for i in inputs]}, expected one [1, 3, H, W] image"
            )
        self._input_name = inputs[0].name
        self._output_name = outputs[0].name
        meta = self._session.get_modelmeta().custom_metadata_map
        task = meta.get("task", "detect")
        if task != "detect":
            raise DetectorConfigError(f"{self.model_path} is a {task!r} export, not a detector")
        fixed_hw = inputs[0].shape[2:]
        if all(isinstance(v, int) and v > 0 for v in fixed_hw):
            self.input_hw_px = (int(fixed_hw[0]), int(fixed_hw[1]))
            if imgsz is not None and _input_hw(imgsz) != self.input_hw_px:
                raise DetectorConfigError(
                    f"{self.model_path} takes a fixed {self.input_hw_px} input; imgsz {imgsz} does not fit it "
                    "(re-export with that imgsz, or dynamic=True)"
                )
        elif imgsz is not None:
            self.input_hw_px = _input_hw(imgsz)
        elif "imgsz" in meta:
            self.input_hw_px = _input_hw(ast.literal_eval(meta["imgsz"]))
        else:
            self.input_hw_px = (DEFAULT_INPUT_SIZE_PX, DEFAULT_INPUT_SIZE_PX)
        end2end_meta = meta.get("end2end")
        self.end2end: bool | None = None if end2end_meta is None else end2end_meta.strip().lower() == "true"
        if labels is not None:
            self.labels = list(labels)
        elif "names" in meta:
            try:
                self.labels = parse_names(meta["names"])
            except (ValueError, SyntaxError) as exc:
                raise DetectorConfigError(f"{self.model_path}: unreadable 'names' metadata ({exc})") from None
        else:
            raise DetectorConfigError(f"{self.model_path} has no 'names' metadata: pass labels=[...] (one per class)")
        out_shape = outputs[0].shape
        if len(out_shape) == 3 and all(isinstance(v, int) for v in out_shape):
            if not is_end2end_layout(out_shape, self.end2end) and out_shape[1] - BOX_VALUES != len(self.labels):
                raise DetectorConfigError(
                    f"{len(self.labels)} labels for an output {out_shape} with {out_shape[1] - BOX_VALUES} classes"
                )
        self._mask = class_mask(self.labels, target_labels)
        self._lock = threading.Lock()

    def raw_output(self, image_rgb: np.ndarray) -> NDArray[np.float32]:
        """The network's raw output for one image, letterboxed to `input_hw_px`."""
        image = check_image(image_rgb)
        blob, _ = letterbox(image, self.input_hw_px)
        with self._lock:
            (out,) = self._session.run([self._output_name], {self._input_name: blob})
        return out

    def detections_from_output(self, output: np.ndarray, image_hw_px: tuple[int, int]) -> list[Detection]:
        """A raw output -> detections in the pixels of an (H, W) image, best first."""
        boxes, scores, classes = postprocess(
            output, self.score_threshold, self.iou_threshold, self._mask, self.max_detections, self.end2end
        )
        height, width = image_hw_px
        box = letterbox_geometry((height, width), self.input_hw_px)
        return _detections(box.to_image(boxes, width, height), scores, classes, self.labels)

    def detect(self, image_rgb: np.ndarray) -> list[Detection]:
        """Detections above the score threshold in full-image pixels, best first."""
        image = check_image(image_rgb)
        return self.detections_from_output(self.raw_output(image), image.shape[:2])
