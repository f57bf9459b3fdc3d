"""ONNX steering models, read with the `onnx` package and rebuilt node by node as a `ChainNet`.

Why not onnx2torch: it gives a `torch.fx` graph of its own modules, not the project's chain, so the
graph would still have to be walked and mapped here (VisualBackProp, `pilotnet info` and the chain
checkpoint need `ChainNet`'s conv layers in `features`); it also pins torchvision, which must match
torch's exact version. Reading the protobuf with `onnx` and mapping the handful of node types a
PilotNet-style network uses is less code than adapting its output, and every node it does not know
is refused by name instead of being carried along unexplained.

What maps (the graph must be one chain: each node reads the previous node's output only):
- Conv (square or not, explicit or SAME pads, no groups or dilation), a zero Pad before it,
  BatchNormalization, Relu, LeakyRelu, Elu, Tanh, Sigmoid, Softplus, MaxPool and AveragePool
  (unpadded), GlobalAveragePool and GlobalMaxPool;
- Flatten, or Reshape to (batch, -1), also with the shape computed from Shape/Gather/Concat; a
  Transpose to NHWC just before it (TensorFlow's flatten order) becomes `FlattenNHWC`, and one from
  NHWC at the input is dropped (the chain takes NCHW, as the project's models do);
- Gemm, or MatMul by a constant, as Linear; Dropout, Identity and a Cast to float as nothing;
- Add, Sub, Mul, Div by a constant: before the first layer they are the normalisation (one scale
  and offset, or one per channel folded into an unpadded first conv); right after a conv or dense
  layer they are folded into its weights.

Safety: the file is read whole only under `MAX_BYTES`, parsed from memory with no external data
loaded (a tensor stored in another file is refused, no path the file names is opened), and the
rebuilt chain must give the outputs of onnx's own `ReferenceEvaluator` on random images (max error
relative to the outputs' size <= `TOLERANCE`) before it is used.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
from torch import nn

from pilotnet.errors import CheckpointError
from pilotnet.model.chain import Affine, ChainNet, FlattenNHWC, Normalization

if TYPE_CHECKING:
    import onnx

MAX_BYTES = 256 * 2**20  # a PilotNet is about 1 MiB; far larger is not a steering chain
MAX_NODES = 4096
MAX_SIDE = 4096  # input height and width, as `pilotnet import model --input-size`
MAX_BATCH = 64  # a graph fixed to a batch size is checked on batches of that size
TOLERANCE = 1e-4  # max |rebuilt - reference| relative to the reference outputs' size
_BATCH = -(2**40)  # stands for the batch size in shapes computed from the data (Shape nodes)
_MODEL_TAGS = {0x12, 0x1A, 0x22, 0x28, 0x32, 0x3A, 0x42, 0x72}  # ModelProto fields 2..8, 14
_INPUT_TYPES = {1: np.float32, 11: np.float64, 2: np.uint8}  # TensorProto FLOAT, DOUBLE, UINT8
_ACTIVATIONS = {
    "Relu": lambda a: nn.ReLU(),
    "LeakyRelu": lambda a: nn.LeakyReLU(float(a.get("alpha", 0.01))),
    "Elu": lambda a: nn.ELU(float(a.get("alpha", 1.0))),
    "Tanh": lambda a: nn.Tanh(),
    "Sigmoid": lambda a: nn.Sigmoid(),
    "Softplus": lambda a: nn.Softplus(),
}
_PASS = {"Dropout", "Identity"}
# Shape arithmetic on constants (an exporter's padding or flatten sizes), computed at load time;
# each output is no larger than its inputs, but ConstantOfShape's, which is bounded.
_FOLDED = {"ConstantOfShape", "Slice", "Reshape", "Transpose", "Add", "Sub", "Mul", "Div", "Neg"}
MAX_FOLDED = 2**16


@dataclass
class OnnxImport:
    """A rebuilt chain, the input it takes and what was assumed or checked."""

    model: ChainNet
    input_shape: tuple[int, int, int]  # (C, H, W)
    max_error: float  # against the ONNX reference evaluator, relative
    notes: list[str] = field(default_factory=list)


def looks_like_onnx(head: bytes, path: Path) -> bool:
    """Whether the first bytes are a ModelProto's (its ir_version field, then another field), or
    the name ends in .onnx and the bytes are no zip or pickle (so a damaged file is told as ONNX)."""
    if len(head) >= 3 and head[0] == 0x08 and 1 <= head[1] <= 0x7F and head[2] in _MODEL_TAGS:
        return True
    return path.suffix.lower() == ".onnx" and not head.startswith((b"PK", b"\x80"))


# --- reading the file ----------------------------------------------------------------------


def _read(path: Path) -> onnx.ModelProto:
    """The parsed model, read whole only under MAX_BYTES; nothing outside the file is opened."""
    import onnx
    from google.protobuf.message import DecodeError

    try:
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
    if len(data) > MAX_BYTES:
        raise CheckpointError(
            f"{path}: over {MAX_BYTES >> 20} MiB, more than an ONNX steering model holds; not read"
        )
    model = onnx.ModelProto()
    try:
        model.ParseFromString(data)
    except (DecodeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: not an ONNX model (damaged or truncated: {e})") from None
    if model.ir_version < 1 or not model.graph.node:
        raise CheckpointError(f"{path}: not an ONNX model (no graph of nodes)")
    if len(model.graph.node) > MAX_NODES:
        raise CheckpointError(
            f"{path}: {len(model.graph.node)} nodes, more than the {MAX_NODES} a chain may have"
        )
    _refuse_external_data(path, model.graph)
    return model


def _tensors_of(graph: onnx.GraphProto) -> list[onnx.TensorProto]:
    """Every tensor the graph holds: initializers and node attributes, subgraphs included."""
    found = list(graph.initializer)
    for node in graph.node:
        for a in node.attribute:
            found += ([a.t] if a.HasField("t") else []) + list(a.tensors)
            for g in ([a.g] if a.HasField("g") else []) + list(a.graphs):
                found += _tensors_of(g)
    return found


def _refuse_external_data(path: Path, graph: onnx.GraphProto) -> None:
    import onnx

    for t in _tensors_of(graph):
        if t.data_location == onnx.TensorProto.EXTERNAL or len(t.external_data) > 0:
            where = {e.key: e.value for e in t.external_data}.get("location", "?")
            raise CheckpointError(
                f"{path}: tensor {t.name!r} is stored in another file ({where!r}); only "
                "self-contained ONNX files are read, no path a file names is opened"
            )
    if len(graph.sparse_initializer) > 0:
        raise CheckpointError(f"{path}: sparse initializers cannot be mapped onto a chain")


def _constants(path: Path, graph: onnx.GraphProto) -> dict[str, np.ndarray]:
    from onnx import numpy_helper

    out = {}
    for t in graph.initializer:
        try:
            out[t.name] = np.array(numpy_helper.to_array(t))  # writable, for torch
        except (ValueError, TypeError) as e:  # dims that the data does not fill, unknown dtype
            raise CheckpointError(f"{path}: initializer {t.name!r} is damaged ({e})") from None
    return out


def _input(
    path: Path, graph: onnx.GraphProto, size: tuple[int, int] | None
) -> tuple[str, list[int], int]:
    """The one image input: its name, its dims (batch as _BATCH where not fixed), its elem type."""
    inits = {t.name for t in graph.initializer}
    inputs = [i for i in graph.input if i.name not in inits]
    if len(inputs) != 1 or len(graph.output) != 1:
        raise CheckpointError(
            f"{path}: {len(inputs)} inputs and {len(graph.output)} outputs; a steering chain has "
            "one image in and one value out"
        )
    t = inputs[0].type.tensor_type
    if t.elem_type not in _INPUT_TYPES:
        raise CheckpointError(f"{path}: input {inputs[0].name!r} is not float or uint8 pixels")
    dims = [d.dim_value if d.HasField("dim_value") and d.dim_value > 0 else 0 for d in t.shape.dim]
    if len(dims) != 4:
        raise CheckpointError(f"{path}: input {inputs[0].name!r} has {len(dims)} dims, not 4")
    if 0 in dims[1:]:
        if size is None:
            raise CheckpointError(
                f"{path}: the graph's input size is not fixed ({dims}); give --input-size"
            )
        dims = _fill_size(dims, size)
    if max(dims[1:]) > MAX_SIDE or dims[0] > MAX_BATCH:
        raise CheckpointError(
            f"{path}: input {dims} is over {MAX_SIDE} pixels a side or {MAX_BATCH} images"
        )
    return inputs[0].name, [dims[0] or _BATCH, *dims[1:]], t.elem_type


def _fill_size(dims: list[int], size: tuple[int, int]) -> list[int]:
    """The unfixed height and width of an NCHW or NHWC input, from --input-size."""
    if dims[3] in (1, 3) and dims[1] == 0:  # (B, H, W, C)
        return [dims[0], size[0], size[1], dims[3]]
    return [dims[0], dims[1] or 3, size[0], size[1]]


# --- the chain -----------------------------------------------------------------------------


def _attrs(node: onnx.NodeProto) -> dict[str, Any]:
    from onnx import helper

    out = {}
    for a in node.attribute:
        v = helper.get_attribute_value(a)
        out[a.name] = v.decode() if isinstance(v, bytes) else v
    return out


def _formula(scale: float, offset: float) -> str:
    """'x/127.5-1', 'x*2-1', 'none' for a normalisation's scale and offset."""
    if scale == 1.0 and offset == 0.0:
        return "none"
    inv = 1.0 / scale if scale else 0.0
    divides = abs(inv) > 1 and abs(inv - round(inv, 3)) < 1e-6 * abs(inv)
    return (f"x/{inv:g}" if divides else f"x*{scale:g}") + (f"{offset:+g}" if offset else "")


@dataclass
class _Chain:
    """Walks the nodes in their (topological) order, keeping the current tensor and its shape."""

    path: Path
    consts: dict[str, np.ndarray]
    current: str
    shape: tuple[int, ...]  # (C, H, W) while an image, (n,) after the flatten
    batch: int = _BATCH  # the graph's fixed batch size, or _BATCH
    opset: int = 17  # of the default domain, for constants computed by the reference
    scale: np.ndarray = field(default_factory=lambda: np.ones(1))  # (1,) or one per channel
    offset: np.ndarray = field(default_factory=lambda: np.zeros(1))
    normalised: bool = False  # the graph holds a normalisation
    input_nhwc: bool = False
    nhwc: bool = False  # a Transpose to NHWC waits for the flatten
    features: list[nn.Module] = field(default_factory=list)
    head: list[nn.Module] = field(default_factory=list)

    def refuse(self, node: onnx.NodeProto, why: str) -> CheckpointError:
        return CheckpointError(f"{self.path}: node {node.op_type} {node.name!r}: {why}")

    def add(self, m: nn.Module) -> None:
        (self.head if len(self.shape) == 1 else self.features).append(m)

    def const(self, node: onnx.NodeProto, i: int, required: bool = True) -> np.ndarray | None:
        name = node.input[i] if i < len(node.input) else ""
        if not name:
            if required:
                raise self.refuse(node, f"input {i} is missing")
            return None
        if name not in self.consts:
            raise self.refuse(node, f"input {name!r} is not a constant of the file")
        return self.consts[name]

    def image(self, node: onnx.NodeProto) -> tuple[int, int, int]:
        if len(self.shape) != 3 or self.nhwc:
            raise self.refuse(node, "needs an NCHW image here (after the flatten or a Transpose)")
        c, h, w = self.shape
        return c, h, w

    def set_image(self, node: onnx.NodeProto, c: int, h: int, w: int) -> None:
        if h < 1 or w < 1:
            raise self.refuse(node, f"the input is too small (it gives {h}x{w})")
        self.shape = (c, h, w)

    def step(self, node: onnx.NodeProto) -> None:
        """Map one node; attributes or inputs that do not fit its op are refused by its name."""
        if node.domain not in ("", "ai.onnx"):
            raise self.refuse(node, f"an operator of domain {node.domain!r} cannot be mapped")
        if not node.output:
            raise self.refuse(node, "a node without outputs")
        try:
            self._step(node)
        except (ValueError, KeyError, TypeError, IndexError, StopIteration) as e:
            raise self.refuse(node, f"malformed ({type(e).__name__}: {e})") from None

    def _step(self, node: onnx.NodeProto) -> None:
        data = [i for i in node.input if i and i not in self.consts]
        if not data:
            self.consts[node.output[0]] = _fold(self, node)
            return
        if data != [self.current]:
            raise self.refuse(
                node,
                "the graph is not one chain: this node reads a tensor other than the previous "
                "node's output alone (a skip connection or a branch)",
            )
        if node.op_type == "Shape":
            self.consts[node.output[0]] = self.shape_value(node)
            return
        _map(self, node)
        self.current = node.output[0]

    def shape_value(self, node: onnx.NodeProto) -> np.ndarray:
        s = self.shape if not self.nhwc else (self.shape[1], self.shape[2], self.shape[0])
        full = np.array([self.batch, *s], np.int64)
        a = _attrs(node)
        return full[a.get("start", 0) : a.get("end", len(full))]


def _fold(chain: _Chain, node: onnx.NodeProto) -> np.ndarray:
    """A node on constants only (shape arithmetic, weights passed through Identity) as numpy."""
    from onnx import helper, numpy_helper

    op, a = node.op_type, _attrs(node)
    ins = [chain.consts[i] if i else None for i in node.input]
    if op == "Constant":
        if "value" in a:
            return numpy_helper.to_array(a["value"])
        for key, dtype in (("value_float", np.float32), ("value_floats", np.float32)):
            if key in a:
                return np.asarray(a[key], dtype)
        for key in ("value_int", "value_ints"):
            if key in a:
                return np.asarray(a[key], np.int64)
        raise chain.refuse(node, "a constant of a kind that cannot be mapped")
    if op == "Identity":
        return np.asarray(ins[0])
    if op == "Cast":
        return np.asarray(ins[0]).astype(helper.tensor_dtype_to_np_dtype(a["to"]))
    if op == "Gather":
        return np.take(np.asarray(ins[0]), np.asarray(ins[1], np.int64), axis=a.get("axis", 0))
    if op in ("Unsqueeze", "Squeeze"):
        axes = a.get("axes", ins[1] if len(ins) > 1 else None)
        return _squeeze(op, np.asarray(ins[0]), None if axes is None else list(axes))
    if op == "Concat":
        return np.concatenate([np.atleast_1d(v) for v in ins if v is not None], axis=a["axis"])
    if op not in _FOLDED or (op == "ConstantOfShape" and np.prod(np.asarray(ins[0])) > MAX_FOLDED):
        raise chain.refuse(node, "a computation on constants that cannot be mapped")
    return _evaluate(chain, node, ins)


def _evaluate(chain: _Chain, node: onnx.NodeProto, ins: list) -> np.ndarray:
    """One node on constants, by onnx's reference implementation of the graph's opset."""
    from onnx import helper
    from onnx.reference import ReferenceEvaluator

    names = [f"in{i}" if v is not None else "" for i, v in enumerate(ins)]
    one = helper.make_node(node.op_type, names, ["out"], domain=node.domain)
    one.attribute.extend(node.attribute)
    try:
        feed = {n: v for n, v in zip(names, ins, strict=True) if n}
        out = cast(list, ReferenceEvaluator(one, opsets={"": chain.opset}).run(None, feed))[0]
    except Exception as e:  # the evaluator raises many kinds for inputs that do not fit
        raise chain.refuse(node, f"cannot be computed ({type(e).__name__}: {e})") from None
    return np.asarray(out)


def _squeeze(op: str, x: np.ndarray, axes: list[int] | None) -> np.ndarray:
    if op == "Squeeze":
        return np.squeeze(x) if not axes else np.squeeze(x, axis=tuple(int(v) for v in axes))
    n = x.ndim + len(axes or [])
    return np.expand_dims(x, tuple(sorted(int(v) % n for v in axes or [])))


def _map(chain: _Chain, node: onnx.NodeProto) -> None:
    """One node on the chain's tensor, as torch modules (or nothing, or folded into the last)."""
    op, a = node.op_type, _attrs(node)
    if op in _PASS or (op == "Cast" and a.get("to") == 1):
        return
    if op in _ACTIVATIONS:
        chain.add(_ACTIVATIONS[op](a))
    elif op == "Conv":
        _conv(chain, node, a)
    elif op == "Pad":
        _pad(chain, node, a)
    elif op in ("MaxPool", "AveragePool", "GlobalAveragePool", "GlobalMaxPool"):
        _pool(chain, node, a)
    elif op == "BatchNormalization":
        _batch_norm(chain, node, a)
    elif op in ("Flatten", "Reshape", "Squeeze", "Unsqueeze"):
        _flatten(chain, node, a)
    elif op == "Transpose":
        _transpose(chain, node, a)
    elif op in ("Gemm", "MatMul"):
        _dense(chain, node, a)
    elif op in ("Add", "Sub", "Mul", "Div"):
        _elementwise(chain, node)
    else:
        raise chain.refuse(node, "an operator that cannot be mapped onto a conv/dense chain")


def _pads(chain: _Chain, node: onnx.NodeProto, a: dict, k: tuple[int, int], s: tuple[int, int]):
    """(top, left, bottom, right) of a conv from `pads` or `auto_pad`."""
    auto = a.get("auto_pad", "NOTSET")
    if auto in ("NOTSET", ""):
        t, left, b, r = (int(v) for v in a.get("pads", [0, 0, 0, 0]))
        return t, left, b, r
    if auto == "VALID":
        return 0, 0, 0, 0
    if auto not in ("SAME_UPPER", "SAME_LOWER"):
        raise chain.refuse(node, f"auto_pad {auto!r} cannot be mapped")
    _, h, w = chain.shape
    out = []
    for size, kk, ss in ((h, k[0], s[0]), (w, k[1], s[1])):
        total = max((-(-size // ss) - 1) * ss + kk - size, 0)
        small, big = total // 2, total - total // 2
        out.append((small, big) if auto == "SAME_UPPER" else (big, small))
    return out[0][0], out[1][0], out[0][1], out[1][1]


def _conv(chain: _Chain, node: onnx.NodeProto, a: dict) -> None:
    c, h, w = chain.image(node)
    weight, bias = chain.const(node, 1), chain.const(node, 2, required=False)
    assert weight is not None
    if weight.ndim != 4 or weight.shape[1] != c or int(a.get("group", 1)) != 1:
        raise chain.refuse(node, f"weight {weight.shape} is not a plain conv on {c} channels")
    if any(int(d) != 1 for d in a.get("dilations", [1, 1])):
        raise chain.refuse(node, "a dilated conv cannot be mapped")
    k = (int(weight.shape[2]), int(weight.shape[3]))
    sh, sw = (int(v) for v in a.get("strides", [1, 1]))
    t, left, b, r = _pads(chain, node, a, k, (sh, sw))
    symmetric = t == b and left == r
    if not symmetric:
        chain.add(nn.ZeroPad2d((left, r, t, b)))
    conv = nn.Conv2d(c, weight.shape[0], k, (sh, sw), (t, left) if symmetric else 0)
    with torch.no_grad():
        conv.weight.copy_(torch.from_numpy(np.array(weight, np.float32)))
        assert conv.bias is not None
        conv.bias.copy_(torch.zeros(weight.shape[0]) if bias is None else torch.from_numpy(bias))
    chain.add(conv)
    chain.set_image(
        node,
        int(weight.shape[0]),
        (h + t + b - k[0]) // sh + 1,
        (w + left + r - k[1]) // sw + 1,
    )


def _pad(chain: _Chain, node: onnx.NodeProto, a: dict) -> None:
    """A zero Pad of height and width only, as ZeroPad2d (read as the next conv's padding)."""
    c, h, w = chain.image(node)
    pads = a.get("pads", chain.const(node, 1, required=False))
    value = chain.const(node, 2, required=False)
    axes = chain.const(node, 3, required=False)
    if pads is None or a.get("mode", "constant") != "constant" or axes is not None:
        raise chain.refuse(node, "only a zero padding of all four dims maps onto the chain")
    p = [int(v) for v in np.asarray(pads).reshape(-1)]
    if len(p) != 8 or any(p[i] for i in (0, 1, 4, 5)) or min(p) < 0:
        raise chain.refuse(node, f"pads {p} are not a padding of height and width")
    if value is not None and float(np.asarray(value).reshape(-1)[0]) != 0.0:
        raise chain.refuse(node, "a padding with another value than zero cannot be mapped")
    top, left, bottom, right = p[2], p[3], p[6], p[7]
    chain.add(nn.ZeroPad2d((left, right, top, bottom)))
    chain.set_image(node, c, h + top + bottom, w + left + right)


def _pool(chain: _Chain, node: onnx.NodeProto, a: dict) -> None:
    c, h, w = chain.image(node)
    if node.op_type.startswith("Global"):
        k, s = (h, w), (h, w)
    else:
        ks, st = (int(v) for v in a["kernel_shape"]), (int(v) for v in a.get("strides", [1, 1]))
        k, s = (next(ks), next(ks)), (next(st), next(st))
        pads = [int(v) for v in a.get("pads", [0, 0, 0, 0])]
        if any(pads) or a.get("auto_pad", "NOTSET") not in ("NOTSET", "VALID", ""):
            raise chain.refuse(node, "padded pooling cannot be mapped")
        if int(a.get("ceil_mode", 0)) or any(int(d) != 1 for d in a.get("dilations", [1, 1])):
            raise chain.refuse(node, "pooling with ceil_mode or dilations cannot be mapped")
    cls = nn.MaxPool2d if "Max" in node.op_type else nn.AvgPool2d
    chain.add(cls(k, s))
    chain.set_image(node, c, (h - k[0]) // s[0] + 1, (w - k[1]) // s[1] + 1)


def _batch_norm(chain: _Chain, node: onnx.NodeProto, a: dict) -> None:
    if int(a.get("training_mode", 0)):
        raise chain.refuse(node, "a batch norm in training mode cannot be mapped")
    if chain.nhwc:
        raise chain.refuse(node, "a batch norm on NHWC data cannot be mapped")
    n = chain.shape[0]
    gamma, beta, mean, var = (chain.const(node, i) for i in range(1, 5))
    if any(v is None or v.shape != (n,) for v in (gamma, beta, mean, var)):
        raise chain.refuse(node, f"its parameters do not have the {n} channels before it")
    bn: nn.Module = (nn.BatchNorm2d if len(chain.shape) == 3 else nn.BatchNorm1d)(
        n, eps=float(a.get("epsilon", 1e-5))
    )
    with torch.no_grad():
        for target, v in (("weight", gamma), ("bias", beta)):
            getattr(bn, target).copy_(torch.from_numpy(np.asarray(v, np.float32)))
        bn.running_mean.copy_(torch.from_numpy(np.asarray(mean, np.float32)))  # type: ignore[operator]
        bn.running_var.copy_(torch.from_numpy(np.asarray(var, np.float32)))  # type: ignore[operator]
    chain.add(bn.eval())


def _flatten(chain: _Chain, node: onnx.NodeProto, a: dict) -> None:
    """Flatten, or a Reshape/Squeeze that keeps the batch and flattens the rest."""
    op = node.op_type
    if len(chain.shape) == 1:  # already flat: (B, n) to (B, n) or, for one value, (B,)
        target = chain.const(node, 1) if op == "Reshape" else None
        ok = target is None or _keeps_batch(
            target, chain.shape[0], chain.batch, chain.shape[0] == 1
        )
        if op == "Flatten" or (ok and (op != "Unsqueeze" or chain.shape[0] == 1)):
            return
        raise chain.refuse(node, f"a reshape of {chain.shape[0]} features to {target}")
    n = int(np.prod(chain.shape))
    if op == "Flatten":
        ok = int(a.get("axis", 1)) == 1
    elif op == "Squeeze":  # (B, C, 1, 1), after a global pooling, to (B, C)
        axes = a.get("axes", chain.const(node, 1, required=False))
        if axes is None:  # every axis of size 1: a batch of one too
            ok = chain.shape[1:] == (1, 1) and chain.batch != 1 and chain.shape[0] != 1
        else:
            spatial = sorted(int(v) % 4 for v in np.asarray(axes).reshape(-1)) == [2, 3]
            ok = chain.shape[1:] == (1, 1) and spatial
    else:
        target = chain.const(node, 1) if op == "Reshape" else None
        ok = target is not None and _keeps_batch(target, n, chain.batch, False)
    if not ok:
        raise chain.refuse(node, f"only a flatten to (batch, {n}) maps onto the chain")
    chain.shape, nhwc, chain.nhwc = (n,), chain.nhwc, False
    chain.add(FlattenNHWC() if nhwc else nn.Flatten())


def _keeps_batch(target: np.ndarray, n: int, batch: int, allow_1d: bool) -> bool:
    """Whether a Reshape target is (batch, n): 0, -1 or the batch first, -1 or n second."""
    t = [int(v) for v in np.asarray(target).reshape(-1)]
    if allow_1d and t in ([-1], [batch]):
        return True
    return len(t) == 2 and ((t[0] in (0, batch) and t[1] in (-1, n)) or (t[0] == -1 and t[1] == n))


def _transpose(chain: _Chain, node: onnx.NodeProto, a: dict) -> None:
    perm = [int(v) for v in a.get("perm", [])]
    built = chain.features or chain.head
    uniform = chain.scale.size == 1
    if (
        perm == [0, 3, 1, 2]
        and not built
        and uniform
        and not chain.input_nhwc
        and len(chain.shape) == 3
    ):
        h, w, c = chain.shape  # the graph input was (B, H, W, C)
        chain.shape, chain.input_nhwc = (c, h, w), True
    elif perm == [0, 2, 3, 1] and len(chain.shape) == 3 and not chain.nhwc:
        chain.nhwc = True  # only a flatten may follow: it becomes FlattenNHWC
    else:
        raise chain.refuse(node, f"a Transpose {perm} cannot be mapped")


def _dense(chain: _Chain, node: onnx.NodeProto, a: dict) -> None:
    if len(chain.shape) != 1:
        raise chain.refuse(node, "a dense layer on an image (no flatten before it)")
    if node.input[0] != chain.current or int(a.get("transA", 0)):
        raise chain.refuse(node, "a dense layer whose weights come first cannot be mapped")
    weight, bias = chain.const(node, 1), chain.const(node, 2, required=False)
    assert weight is not None
    if weight.ndim != 2:
        raise chain.refuse(node, f"weight {weight.shape} is not a matrix")
    w = weight.T if node.op_type == "MatMul" or not int(a.get("transB", 0)) else weight
    w = w * float(a.get("alpha", 1.0))
    if w.shape[1] != chain.shape[0]:
        raise chain.refuse(
            node, f"weight {weight.shape} does not take the {chain.shape[0]} features before it"
        )
    b = np.zeros(w.shape[0]) if bias is None else np.asarray(bias) * float(a.get("beta", 1.0))
    if b.size not in (1, w.shape[0]):
        raise chain.refuse(node, f"bias {b.shape} does not fit {w.shape[0]} outputs")
    lin = nn.Linear(w.shape[1], w.shape[0])
    with torch.no_grad():
        lin.weight.copy_(torch.from_numpy(np.ascontiguousarray(w, np.float32)))
        lin.bias.copy_(torch.from_numpy(np.broadcast_to(b.reshape(-1), (w.shape[0],)).copy()))
    chain.add(lin)
    chain.shape = (w.shape[0],)


def _elementwise(chain: _Chain, node: onnx.NodeProto) -> None:
    """A constant Add/Sub/Mul/Div: the normalisation first, else folded into the layer before."""
    op, first = node.op_type, node.input[0] == chain.current
    k = np.asarray(chain.consts[node.input[1] if first else node.input[0]], np.float64)
    if op == "Div" and not first:
        raise chain.refuse(node, "a constant divided by the data cannot be mapped")
    if not chain.features and not chain.head:
        pairs = [_affine(op, first, float(v)) for v in _channel_vector(chain, node, k)]
        s, o = (np.array(v) for v in zip(*pairs, strict=True))
        chain.scale, chain.offset = chain.scale * s, chain.offset * s + o
        chain.normalised = True
        return
    last = (chain.head or chain.features)[-1]
    if not isinstance(last, (nn.Conv2d, nn.Linear)) or chain.nhwc:
        raise chain.refuse(
            node, "a constant operation that is neither the normalisation nor after a layer"
        )
    n = last.out_channels if isinstance(last, nn.Conv2d) else last.out_features
    if k.size != 1 and not _per_output(k, n, isinstance(last, nn.Conv2d)):
        raise chain.refuse(node, f"a constant of shape {k.shape} does not act per output")
    vec = np.broadcast_to(k.reshape(-1), (n,))
    scales, offsets = zip(*(_affine(op, first, float(v)) for v in vec), strict=True)
    assert last.bias is not None
    with torch.no_grad():
        scale = torch.tensor(scales, dtype=torch.float32)
        last.weight.mul_(scale.view(-1, *([1] * (last.weight.dim() - 1))))
        last.bias.mul_(scale).add_(torch.tensor(offsets, dtype=torch.float32))


def _channel_vector(chain: _Chain, node: onnx.NodeProto, k: np.ndarray) -> np.ndarray:
    """A normalisation constant as one value, or as one per channel of an NCHW image."""
    if k.size == 1 or np.all(k == k.reshape(-1)[0]):
        return k.reshape(-1)[:1]
    c = chain.shape[0]
    if len(chain.shape) == 3 and not chain.nhwc and list(k.shape) in ([c, 1, 1], [1, c, 1, 1]):
        return k.reshape(-1)
    raise chain.refuse(node, f"a constant of shape {k.shape} is not one value or one per channel")


def _normaliser(path: Path, chain: _Chain) -> tuple[float, float, str | None]:
    """The chain's one scale and offset; a per-channel one is folded into the first conv."""
    s, o = chain.scale, chain.offset
    if np.all(s == s[0]) and np.all(o == o[0]):
        return float(s[0]), float(o[0]), None
    first = chain.features[0]
    if not isinstance(first, nn.Conv2d) or any(first.padding):
        raise CheckpointError(
            f"{path}: a normalisation per channel before a padded first conv cannot be mapped "
            "(the padding would be normalised too)"
        )
    with torch.no_grad():  # conv(x * s + o) = conv with W * s, and b + sum(W * o)
        ts = torch.tensor(s, dtype=torch.float32).view(1, -1, 1, 1)
        to = torch.tensor(o, dtype=torch.float32).view(1, -1, 1, 1)
        assert first.bias is not None
        first.bias.add_((first.weight * to).sum((1, 2, 3)))
        first.weight.mul_(ts)
    text = ", ".join(f"x*{a:.4g}{b:+.4g}" for a, b in zip(s, o, strict=True))
    return 1.0, 0.0, f"normalisation per channel ({text}) read from the graph, folded into conv 1"


def _per_output(k: np.ndarray, n: int, conv: bool) -> bool:
    """Whether a constant broadcasts along the output channels alone: (n,1,1), (1,n,1,1), (n,)..."""
    shape = list(k.shape)
    if conv:
        return shape in ([n, 1, 1], [1, n, 1, 1])
    return shape in ([n], [1, n])


def _affine(op: str, data_first: bool, k: float) -> tuple[float, float]:
    """(scale, offset) of y = op(x, k) (or op(k, x)) as y = x * scale + offset."""
    if op == "Add":
        return 1.0, k
    if op == "Mul":
        return k, 0.0
    if op == "Div":
        return 1.0 / k, 0.0
    return (1.0, -k) if data_first else (-1.0, k)  # Sub: x - k, or k - x


# --- checking and loading ------------------------------------------------------------------


def _reference_error(
    path: Path, model: onnx.ModelProto, chain: ChainNet, name: str, shape: tuple, inp: tuple
) -> float:
    """Largest |chain - ReferenceEvaluator| over random images, relative to the outputs' size.

    `shape` is the chain's (C, H, W); `inp` is (whether the graph takes (B, H, W, C), its input's
    element type, its fixed batch size or _BATCH).
    """
    from onnx.reference import ReferenceEvaluator

    (c, h, w), (nhwc, elem, batch) = shape, inp
    gen = torch.Generator().manual_seed(0)
    xs = torch.round(torch.rand(3, max(batch, 1), c, h, w, generator=gen) * 255)
    worst = 0.0
    try:
        ref = ReferenceEvaluator(model)
        for x in xs:  # one batch per run, of the graph's own size where it is fixed
            feed = (x.permute(0, 2, 3, 1) if nhwc else x).numpy().astype(_INPUT_TYPES[elem])
            expected = cast(list, ref.run(None, {name: feed}))[0]
            with torch.no_grad():
                got = chain(x).numpy().reshape(-1)
            expected = np.asarray(expected, np.float64).reshape(-1)
            scale = max(float(np.abs(expected).max()), 1e-6)
            worst = max(worst, float(np.abs(got - expected).max()) / scale)
    except Exception as e:  # the evaluator raises many kinds for a graph it cannot run
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise CheckpointError(
            f"{path}: the ONNX reference cannot run the graph ({first})"
        ) from None
    return worst


def _walk(path: Path, model: onnx.ModelProto, size: tuple[int, int] | None) -> tuple:
    graph = model.graph
    name, dims, elem = _input(path, graph, size)
    opset = max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), default=1)
    chain = _Chain(path, _constants(path, graph), name, tuple(dims[1:]), dims[0], opset)
    for node in graph.node:
        chain.step(node)
    if chain.current != graph.output[0].name:
        raise CheckpointError(
            f"{path}: the graph's output {graph.output[0].name!r} is not the end of its chain"
        )
    if chain.shape != (1,):
        raise CheckpointError(
            f"{path}: the graph ends in {'x'.join(map(str, chain.shape))} values, not one "
            "steering output"
        )
    if not any(isinstance(m, nn.Conv2d) for m in chain.features):
        raise CheckpointError(f"{path}: the graph has no conv layer to explain")
    return chain, name, dims, elem


def load_onnx(
    path: str | os.PathLike, normalize: str | None = None, input_size: tuple[int, int] | None = None
) -> OnnxImport:
    """Rebuild an ONNX file's conv/dense chain as a ChainNet checked against onnx's reference.

    `normalize` is what the pipeline did before the graph (applied before the graph's own
    normalisation, if it has one); `input_size` is needed only where the graph's is not fixed.
    """
    p = Path(path)
    model = _read(p)
    chain, name, dims, elem = _walk(p, model, input_size)
    scale, offset, folded = _normaliser(p, chain)
    net = ChainNet(
        Affine(scale, offset),
        nn.Sequential(*chain.features),
        nn.Sequential(*chain.head),
    ).eval()
    shape = _chw(dims, chain.input_nhwc)
    if shape[0] != 3:
        raise CheckpointError(f"{p}: the graph takes {shape[0]} channels, not a colour image")
    err = _reference_error(p, model, net, name, shape, (chain.input_nhwc, elem, dims[0]))
    if err > TOLERANCE:
        raise CheckpointError(
            f"{p}: the rebuilt chain differs from the ONNX graph by {err:.2g} (relative)"
        )
    notes = [f"checked against the ONNX reference evaluator: max relative error {err:.1e}"]
    if chain.normalised:
        notes.append(folded or f"normalisation {_formula(scale, offset)} read from the graph")
    if normalize is not None:
        user = Normalization.parse(normalize)
        net.normalize = Affine(user.scale * scale, user.offset * scale + offset)
        notes.append(f"normalisation {normalize} (given) applied before the graph")
    elif not chain.normalised:
        notes.append(
            "the graph holds no normalisation: it is taken to take pixels 0..255 "
            "(give --normalize for what its pipeline did before the graph)"
        )
    if chain.input_nhwc:
        notes.append("the graph takes NHWC images; the rebuilt chain takes NCHW")
    return OnnxImport(net, shape, err, notes)


def _chw(dims: list[int], nhwc: bool) -> tuple[int, int, int]:
    return (dims[3], dims[1], dims[2]) if nhwc else (dims[1], dims[2], dims[3])
