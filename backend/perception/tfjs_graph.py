"""A TensorFlow.js graph model (`model.json` + weight shards) run with torch on the CPU.

Some detectors are published only as TFJS graph models inside npm packages. This reads the graph and its
weights (float32, or float16 / affine uint8 / uint16 as TFJS quantises them) and evaluates only the nodes the
asked-for outputs depend on, in TensorFlow's NHWC layout and with TensorFlow's semantics (SAME padding, the
legacy bilinear resize), for the operations convolutional detectors are made of. A graph that needs any other
operation is refused when loaded, naming it. Activations are kept in torch's NCHW layout (what its convolutions
want, so nothing is copied between layers); constants and axes are moved to it once, when loaded.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from backend.errors import ModelError

MAX_GRAPH_BYTES = 16 << 20  # a model.json larger than this is not a detector's graph
_DTYPES = {"float32": np.float32, "int32": np.int32, "bool": np.bool_}
_QUANTISED = {"float16": np.float16, "uint8": np.uint8, "uint16": np.uint16}


def _attr(node: dict, name: str, default=None):
    value = node.get("attr", {}).get(name)
    if value is None:
        return default
    if "s" in value:
        return base64.b64decode(value["s"]).decode()
    if "b" in value:
        return bool(value["b"])
    if "i" in value:
        return int(value["i"])
    if "f" in value:
        return float(value["f"])
    if "list" in value:
        listed = value["list"]
        if "s" in listed:
            return [base64.b64decode(s).decode() for s in listed["s"]]
        return [int(i) for i in listed.get("i", [])]
    return default


def read_weights(manifest: Sequence[dict], folder: Path) -> dict[str, np.ndarray]:
    """Every weight of the manifest's groups, dequantised, by name."""
    weights: dict[str, np.ndarray] = {}
    for group in manifest:
        data = b"".join((folder / Path(p).name).read_bytes() for p in group["paths"])
        offset = 0
        for spec in group["weights"]:
            shape = [int(s) for s in spec["shape"]]
            count = int(np.prod(shape)) if shape else 1
            quantisation = spec.get("quantization")
            stored = _QUANTISED[quantisation["dtype"]] if quantisation else _DTYPES[spec["dtype"]]
            size = count * np.dtype(stored).itemsize
            if offset + size > len(data):
                raise ModelError(f"weight {spec['name']!r} runs past the end of the weight files")
            raw = np.frombuffer(data, dtype=stored, count=count, offset=offset)
            offset += size
            if quantisation and quantisation["dtype"] != "float16":
                raw = raw.astype(np.float32) * float(quantisation["scale"]) + float(quantisation["min"])
            weights[spec["name"]] = np.asarray(raw, dtype=_DTYPES[spec["dtype"]]).reshape(shape)
    return weights


def _same_padding(size: int, kernel: int, stride: int, dilation: int) -> tuple[int, int]:
    """TensorFlow's SAME padding: the output is ceil(size / stride), the extra pixel goes after."""
    out = -(-size // stride)
    total = max((out - 1) * stride + (kernel - 1) * dilation + 1 - size, 0)
    return total // 2, total - total // 2


def _conv(
    x: torch.Tensor, w: torch.Tensor, node: dict, depthwise: bool, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """NCHW input, a filter in torch's layout (`torch_filter`), NCHW output."""
    strides = _attr(node, "strides", [1, 1, 1, 1])
    dilations = _attr(node, "dilations", [1, 1, 1, 1]) or [1, 1, 1, 1]
    padding = _attr(node, "padding", "VALID")
    kh, kw = int(w.shape[2]), int(w.shape[3])
    if padding == "SAME":
        top, bottom = _same_padding(x.shape[2], kh, strides[1], dilations[1])
        left, right = _same_padding(x.shape[3], kw, strides[2], dilations[2])
        x = F.pad(x, (left, right, top, bottom))
    elif padding != "VALID":
        raise ModelError(f"node {node['name']!r}: padding {padding!r} is not supported")
    groups = int(x.shape[1]) if depthwise else 1
    stride, dilation = (strides[1], strides[2]), (dilations[1], dilations[2])
    return F.conv2d(x, w, bias, stride=stride, dilation=dilation, groups=groups)


def torch_filter(w: torch.Tensor, depthwise: bool) -> torch.Tensor:
    """A TF filter, (H, W, in, out) or depthwise (H, W, in, multiplier), as torch's (out, in / groups, H, W)."""
    kh, kw = int(w.shape[0]), int(w.shape[1])
    if depthwise:
        return w.permute(2, 3, 0, 1).reshape(int(w.shape[2]) * int(w.shape[3]), 1, kh, kw).contiguous()
    return w.permute(3, 2, 0, 1).contiguous()


def _fused(node: dict, depthwise: bool) -> Callable:
    fused_ops = _attr(node, "fused_ops", [])
    activations = {"Relu": F.relu, "Relu6": lambda t: torch.clamp(t, 0.0, 6.0)}
    unknown = [op for op in fused_ops if op != "BiasAdd" and op not in activations]
    if unknown:
        raise ModelError(f"node {node['name']!r}: fused operations {unknown} are not supported")

    if fused_ops[:1] != ["BiasAdd"]:
        raise ModelError(f"node {node['name']!r}: a fused convolution must start with BiasAdd, has {fused_ops}")

    def run(x, w, bias, *_):
        y = _conv(x, w, node, depthwise, bias)
        for op in fused_ops[1:]:
            y = activations[op](y)
        return y

    return run


def _resize_bilinear_legacy(x: torch.Tensor, size: torch.Tensor, node: dict) -> torch.Tensor:
    """TF's ResizeBilinear with align_corners and half_pixel_centers both off: source = destination x scale."""
    if _attr(node, "align_corners", False) or _attr(node, "half_pixel_centers", False):
        raise ModelError(f"node {node['name']!r}: only the legacy bilinear resize is supported")
    out_h, out_w = (int(v) for v in size.tolist())
    in_h, in_w = int(x.shape[2]), int(x.shape[3])

    def taps(n_out: int, n_in: int):
        src = np.arange(n_out) * (n_in / n_out)
        lo = np.floor(src).astype(np.int64)
        hi = np.minimum(lo + 1, n_in - 1)
        return torch.from_numpy(lo), torch.from_numpy(hi), torch.from_numpy((src - lo).astype(np.float32))

    y0, y1, fy = taps(out_h, in_h)
    x0, x1, fx = taps(out_w, in_w)
    top = x[:, :, y0] * (1 - fy)[None, None, :, None] + x[:, :, y1] * fy[None, None, :, None]
    return top[:, :, :, x0] * (1 - fx) + top[:, :, :, x1] * fx


def _op(node: dict) -> Callable:
    op = node["op"]
    if op == "_FusedConv2D":
        return _fused(node, depthwise=False)
    if op == "FusedDepthwiseConv2dNative":
        return _fused(node, depthwise=True)
    if op == "Conv2D":
        return lambda x, w: _conv(x, w, node, depthwise=False)
    if op == "DepthwiseConv2dNative":
        return lambda x, w: _conv(x, w, node, depthwise=True)
    if op == "Mean":
        keep = _attr(node, "keep_dims", False)
        return lambda x, axes: x.mean(dim=[_NCHW_AXIS[int(a)] for a in np.atleast_1d(axes.numpy())], keepdim=keep)
    if op == "ConcatV2":
        return lambda *xs: torch.cat(xs[:-1], dim=_NCHW_AXIS[int(xs[-1])])
    if op == "ResizeBilinear":
        return lambda x, size: _resize_bilinear_legacy(x, size, node)
    if op == "MaxPool":
        return lambda x: _max_pool(x, node)
    simple = {
        "Identity": lambda x: x,
        "Mul": torch.mul,
        "Add": torch.add,
        "AddV2": torch.add,
        "Sub": torch.sub,
        "Relu": F.relu,
        "Relu6": lambda x: torch.clamp(x, 0.0, 6.0),
        "Sigmoid": torch.sigmoid,
    }
    if op in simple:
        return simple[op]
    raise ModelError(f"node {node['name']!r}: operation {op!r} is not supported")


_NCHW_AXIS = {0: 0, 1: 2, 2: 3, 3: 1, -1: 1, -2: 3, -3: 2, -4: 0}  # an NHWC axis, in NCHW
_ELEMENTWISE = {"Mul", "Add", "AddV2", "Sub"}
_CONVOLUTIONS = {
    "_FusedConv2D": False,
    "Conv2D": False,
    "FusedDepthwiseConv2dNative": True,
    "DepthwiseConv2dNative": True,
}


def _as_nchw_operand(value: torch.Tensor) -> torch.Tensor:
    """A constant that is broadcast against NHWC activations, made to broadcast the same against NCHW ones."""
    if value.ndim == 1 and value.numel() > 1:
        return value.reshape(-1, 1, 1)
    if value.ndim == 4:
        return value.permute(0, 3, 1, 2).contiguous()
    return value


def _max_pool(x: torch.Tensor, node: dict) -> torch.Tensor:
    k, s = _attr(node, "ksize"), _attr(node, "strides")
    if _attr(node, "padding") == "SAME":
        top, bottom = _same_padding(x.shape[2], k[1], s[1], 1)
        left, right = _same_padding(x.shape[3], k[2], s[2], 1)
        x = F.pad(x, (left, right, top, bottom), value=float("-inf"))
    return F.max_pool2d(x, (k[1], k[2]), (s[1], s[2]))


class TfjsGraph:
    """A graph model's nodes needed for `outputs`, ready to run on one NHWC float input."""

    def __init__(self, model_json: Path, outputs: Sequence[str]) -> None:
        model_json = Path(model_json)
        if model_json.stat().st_size > MAX_GRAPH_BYTES:
            raise ModelError(f"{model_json} is larger than a graph model's description can be")
        try:
            model = json.loads(model_json.read_text())
            nodes = {n["name"]: n for n in model["modelTopology"]["node"]}
            manifest = model["weightsManifest"]
        except (ValueError, KeyError, TypeError) as error:
            raise ModelError(f"{model_json} is not a TFJS graph model: {error}") from None
        weights = read_weights(manifest, model_json.parent)
        self.outputs = tuple(outputs)
        self._order: list[tuple[str, Callable, list[str]]] = []
        self._consts: dict[str, torch.Tensor] = {}
        self.input_name: str | None = None
        seen: set[str] = set()
        for name in self.outputs:
            if name not in nodes:
                raise ModelError(f"the graph has no node {name!r}")
            self._visit(name, nodes, weights, seen)

    def _visit(self, name: str, nodes: dict, weights: dict, seen: set[str]) -> None:
        # Depth-first without recursion: graphs are hundreds of nodes deep.
        stack = [(name, False)]
        while stack:
            current, expanded = stack.pop()
            if current in seen:
                continue
            node = nodes[current]
            inputs = [i.split(":")[0] for i in node.get("input", []) if not i.startswith("^")]
            if not expanded:
                stack.append((current, True))
                stack.extend((i, False) for i in inputs if i not in seen)
                continue
            seen.add(current)
            if node["op"] == "Const":
                if current not in weights:
                    raise ModelError(f"constant {current!r} has no weight in the weight files")
                self._consts[current] = torch.from_numpy(np.array(weights[current]))
            elif node["op"] == "Placeholder":
                if self.input_name not in (None, current):
                    raise ModelError("graphs with more than one input are not supported")
                self.input_name = current
            else:
                if node["op"] in _ELEMENTWISE:
                    inputs = [self._nchw_const(i) if i in self._consts else i for i in inputs]
                if node["op"] in _CONVOLUTIONS:
                    if len(inputs) < 2 or inputs[1] not in self._consts:
                        raise ModelError(f"node {current!r}: a convolution's filter must be a constant")
                    key = f"{inputs[1]}:torch"
                    self._consts[key] = torch_filter(self._consts[inputs[1]], _CONVOLUTIONS[node["op"]])
                    inputs = [inputs[0], key, *inputs[2:]]
                self._order.append((current, _op(node), inputs))

    def _nchw_const(self, name: str) -> str:
        key = f"{name}:nchw"
        if key not in self._consts:
            self._consts[key] = _as_nchw_operand(self._consts[name])
        return key

    @torch.inference_mode()
    def run(self, image_nhwc: np.ndarray) -> dict[str, np.ndarray]:
        """The outputs for one NHWC float input, each in NHWC as TensorFlow gives it."""
        values: dict[str, torch.Tensor] = dict(self._consts)
        image = torch.from_numpy(np.ascontiguousarray(image_nhwc, dtype=np.float32))
        if image.ndim != 4:
            raise ModelError(f"a graph input is (batch, height, width, channels), got shape {tuple(image.shape)}")
        values[self.input_name] = image.permute(0, 3, 1, 2).contiguous()
        for name, fn, inputs in self._order:
            values[name] = fn(*(values[i] for i in inputs))
        return {name: _to_nhwc(values[name]).numpy() for name in self.outputs}


def _to_nhwc(value: torch.Tensor) -> torch.Tensor:
    return value.permute(0, 2, 3, 1).contiguous() if value.ndim == 4 else value
