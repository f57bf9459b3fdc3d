"""Keras `.h5` steering models as torch modules, read with h5py alone: no TensorFlow, no Keras.

Behavioural-cloning projects save PilotNet-like networks as Keras HDF5 files: the architecture
is a JSON `model_config` attribute and the weights are datasets under `model_weights/<layer>/`.
Keras 1, 2 and 3 (legacy `.h5`) spell both a little differently; all map onto one chain:

    ChainNet: normalize (the Lambda layer's job) -> features (crop, conv, activation, batch norm,
              pooling, ...) -> head (flatten in Keras's NHWC order, dense, activation, ...)

taking (B, C, H, W) float pixels 0..255 in the model's own colour order, as the project's other
models do. What needs care, and is tested against Keras itself:
- conv kernels are (kh, kw, in, out) in Keras and (out, in, kh, kw) in torch; dense kernels are
  (in, out) against torch's (out, in);
- Keras flattens (H, W, C), torch (C, H, W): the head's `FlattenNHWC` permutes first, so the dense
  weights are used as stored;
- TensorFlow's "same" padding puts the odd pixel after (bottom, right): a `ZeroPad2d` does that
  where a symmetric conv padding cannot;
- a Lambda layer holds Python bytecode, which is never run (nor unmarshalled) here. The user names
  the normalisation (`normalize="x/127.5-1"`); without it the float constants in the bytecode are
  read as bytes (127.5 and 1.0, say) and matched against the usual formulas, and the import says
  which one it assumed.
"""

from __future__ import annotations

import base64
import json
import math
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from pilotnet.errors import CheckpointError
from pilotnet.model.chain import Affine, ChainNet, Crop2d, FlattenNHWC, Normalization

# Keras 1 names -> Keras 2 names (config keys are translated in `_keras1_config`).
_KERAS1_CLASSES = {"Convolution2D": "Conv2D", "MaxPooling2D": "MaxPooling2D"}
_DROPOUTS = {
    "Dropout",
    "SpatialDropout2D",
    "GaussianDropout",
    "GaussianNoise",
    "ActivityRegularization",
}
_COMMON_NORMALIZATIONS = {  # constants found in a Lambda's bytecode -> the formula they make
    frozenset({127.5, 1.0}): "x/127.5-1",
    frozenset({255.0, 0.5}): "x/255-0.5",
    frozenset({255.0}): "x/255",
    frozenset({128.0, 1.0}): "x/128-1",
    frozenset({128.0}): "x/128-1",
}
DEFAULT_NORMALIZATION = "x/127.5-1"


@dataclass
class KerasImport:
    """A converted model with what the file said about it and what was assumed."""

    model: ChainNet
    input_shape: tuple[int, int, int]  # (C, H, W) the network takes
    normalization: Normalization
    keras_version: str
    notes: list[str] = field(default_factory=list)  # assumptions, one line each


# --- reading the file ------------------------------------------------------------------------


def _attr_text(value: Any) -> str:
    return value.decode("utf-8") if isinstance(value, (bytes, np.bytes_)) else str(value)


def _layer_list(config: dict, path: Path) -> list[dict]:
    """The layers of a Sequential model, or of a functional model that is a single chain."""
    cls, cfg = config.get("class_name"), config.get("config")
    layers = cfg if isinstance(cfg, list) else (cfg or {}).get("layers")
    if cls not in ("Sequential", "Model", "Functional") or not isinstance(layers, list):
        raise CheckpointError(f"{path}: not a Sequential or functional Keras model ({cls!r})")
    if cls != "Sequential":
        _check_chain(layers, path)
    return layers


def _inbound_names(layer: dict) -> list[str]:
    """Names of the layers feeding this one (Keras 2 lists or Keras 3 keras_history records)."""
    names: list[str] = []

    def walk(v: Any) -> None:
        if isinstance(v, dict):
            hist = v.get("keras_history")
            if isinstance(hist, list) and hist:
                names.append(str(hist[0]))
                return
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            if len(v) >= 3 and isinstance(v[0], str) and isinstance(v[1], int):
                names.append(v[0])
            else:
                for x in v:
                    walk(x)

    walk(layer.get("inbound_nodes", []))
    return names


def _check_chain(layers: list[dict], path: Path) -> None:
    for prev, layer in zip(layers, layers[1:], strict=False):
        prev_name = prev.get("name") or prev["config"].get("name")
        if _inbound_names(layer) != [prev_name]:
            name = layer.get("name") or layer["config"].get("name")
            raise CheckpointError(
                f"{path}: layer {name!r} is not fed by the layer before it alone: only chains of "
                "layers (like Sequential) can be imported"
            )


def _weights(root: Any, layer_name: str) -> dict[str, np.ndarray]:
    """A layer's weights by role ('kernel', 'bias', 'gamma', ...), as float32 arrays."""
    if layer_name not in root:
        return {}
    group = root[layer_name]
    out = {}
    for raw in group.attrs.get("weight_names", []):
        name = _attr_text(raw)
        role = name.rsplit("/", 1)[-1].split(":")[0]
        role = {"W": "kernel", "b": "bias"}.get(role.rsplit("_", 1)[-1], role)
        out[role] = np.asarray(group[name], np.float32)
    return out


# --- the Lambda layer --------------------------------------------------------------------------


def _bytecode_floats(function: Any) -> set[float]:
    """Float constants in a Lambda's marshalled bytecode, read as bytes (the code is never loaded).

    marshal writes a float constant as the type byte 'g' (0x67, or 0xe7 when referenced) followed
    by an IEEE double; a false match is possible but only feeds a reported assumption.
    """
    text = function.get("config", {}).get("code") if isinstance(function, dict) else function
    if isinstance(text, list):
        text = text[0]
    try:
        raw = base64.b64decode(str(text), validate=False)
    except (ValueError, TypeError):
        return set()
    found = set()
    for i in range(len(raw) - 8):
        if raw[i] in (0x67, 0xE7):
            (v,) = struct.unpack("<d", raw[i + 1 : i + 9])
            if math.isfinite(v) and v != 0 and 1e-3 <= abs(v) <= 1e3 and v == round(v, 4):
                found.add(v)
    return found


def _lambda_normalization(cfg: dict, given: str | None, name: str) -> tuple[Normalization, str]:
    if given is not None:
        return Normalization.parse(given), ""
    consts = frozenset(_bytecode_floats(cfg.get("function")))
    guess = _COMMON_NORMALIZATIONS.get(consts)
    if guess:
        found = ", ".join(f"{c:g}" for c in sorted(consts))
        note = f"Lambda {name!r}: assumed normalisation {guess} (its code holds {found}; not run)"
    else:
        guess = DEFAULT_NORMALIZATION
        note = f"Lambda {name!r}: assumed normalisation {guess} (its code cannot be read or run)"
    return Normalization.parse(guess), note + "; give --normalize to say otherwise"


# --- layers ------------------------------------------------------------------------------------


def _activation(name: str | None, layer: str) -> nn.Module | None:
    acts: dict[str, nn.Module] = {
        "relu": nn.ReLU(),
        "elu": nn.ELU(),
        "tanh": nn.Tanh(),
        "sigmoid": nn.Sigmoid(),
        "softplus": nn.Softplus(),
        "selu": nn.SELU(),
        "swish": nn.SiLU(),
        "silu": nn.SiLU(),
    }
    if name in (None, "linear"):
        return None
    if name not in acts:
        raise CheckpointError(f"layer {layer!r}: activation {name!r} cannot be mapped")
    return acts[name]


def _pair(v: Any) -> tuple[int, int]:
    if isinstance(v, int):
        return v, v
    return int(v[0]), int(v[1])


def _same_padding(size: int, k: int, s: int) -> tuple[int, int]:
    """TensorFlow's 'same' padding along one axis: (before, after), the odd pixel after."""
    total = max((math.ceil(size / s) - 1) * s + k - size, 0)
    return total // 2, total - total // 2


@dataclass
class _Builder:
    """Walks the layer list keeping the (C, H, W) shape, appending torch modules."""

    path: Path
    shape: tuple[int, int, int]  # (C, H, W) of the current tensor
    features: list[nn.Module] = field(default_factory=list)
    head: list[nn.Module] = field(default_factory=list)
    flat: int | None = None  # features after Flatten; None while still an image

    def add(self, m: nn.Module | None) -> None:
        if m is not None:
            (self.head if self.flat is not None else self.features).append(m)

    def image(self, name: str) -> tuple[int, int, int]:
        if self.flat is not None:
            raise CheckpointError(
                f"{self.path}: layer {name!r} needs an image but comes after Flatten"
            )
        return self.shape

    def conv(self, name: str, cfg: dict, w: dict[str, np.ndarray]) -> None:
        c, h, wd = self.image(name)
        if cfg.get("data_format", "channels_last") != "channels_last":
            raise CheckpointError(f"{self.path}: layer {name!r}: only channels_last is supported")
        (kh, kw), (sh, sw) = _pair(cfg["kernel_size"]), _pair(cfg.get("strides", 1))
        if _pair(cfg.get("dilation_rate", 1)) != (1, 1) or int(cfg.get("groups", 1)) != 1:
            raise CheckpointError(f"{self.path}: layer {name!r}: dilated or grouped conv")
        kernel = w.get("kernel")
        if kernel is None or kernel.shape[:3] != (kh, kw, c):
            got = None if kernel is None else kernel.shape
            raise CheckpointError(
                f"{self.path}: layer {name!r}: kernel {got} does not fit {kh}x{kw}x{c} inputs"
            )
        pad = (0, 0, 0, 0)
        if cfg.get("padding", "valid") == "same":
            (pt, pb), (pl, pr) = _same_padding(h, kh, sh), _same_padding(wd, kw, sw)
            pad = (pl, pr, pt, pb)
        sym = pad[0] == pad[1] and pad[2] == pad[3]
        conv = nn.Conv2d(c, kernel.shape[3], (kh, kw), (sh, sw), (pad[2], pad[0]) if sym else 0)
        if not sym:
            self.add(nn.ZeroPad2d(pad))
        with torch.no_grad():
            conv.weight.copy_(torch.from_numpy(kernel.transpose(3, 2, 0, 1).copy()))
            assert conv.bias is not None
            conv.bias.copy_(
                torch.from_numpy(w["bias"]) if "bias" in w else torch.zeros(kernel.shape[3])
            )
        self.add(conv)
        h = (h + pad[2] + pad[3] - kh) // sh + 1
        wd = (wd + pad[0] + pad[1] - kw) // sw + 1
        self._set_image(name, kernel.shape[3], h, wd)
        self.add(_activation(cfg.get("activation"), name))

    def _set_image(self, name: str, c: int, h: int, w: int) -> None:
        if h < 1 or w < 1:
            raise CheckpointError(f"{self.path}: layer {name!r}: the input is too small ({h}x{w})")
        self.shape = (c, h, w)

    def pool(self, name: str, cfg: dict, kind: str) -> None:
        c, h, w = self.image(name)
        (kh, kw) = _pair(cfg.get("pool_size", 2))
        (sh, sw) = _pair(cfg.get("strides") or (kh, kw))
        if cfg.get("padding", "valid") != "valid":
            raise CheckpointError(f"{self.path}: layer {name!r}: only 'valid' pooling is supported")
        pool_cls = nn.MaxPool2d if kind == "max" else nn.AvgPool2d
        self.add(pool_cls((kh, kw), (sh, sw)))
        self._set_image(name, c, (h - kh) // sh + 1, (w - kw) // sw + 1)

    def batch_norm(self, name: str, cfg: dict, w: dict[str, np.ndarray]) -> None:
        n = self.flat if self.flat is not None else self.shape[0]
        bn: nn.Module = (nn.BatchNorm1d if self.flat is not None else nn.BatchNorm2d)(
            n, eps=float(cfg.get("epsilon", 1e-3))
        )
        with torch.no_grad():
            for role, target in (("gamma", "weight"), ("beta", "bias")):
                if role in w:
                    getattr(bn, target).copy_(torch.from_numpy(w[role]))
            bn.running_mean.copy_(torch.from_numpy(w["moving_mean"]))  # type: ignore[operator]
            bn.running_var.copy_(torch.from_numpy(w["moving_variance"]))  # type: ignore[operator]
        if self.flat is not None and n != w["moving_mean"].shape[0]:
            raise CheckpointError(
                f"{self.path}: layer {name!r}: {w['moving_mean'].shape[0]} != {n}"
            )
        self.add(bn.eval())

    def flatten(self) -> None:
        c, h, w = self.shape
        self.add(FlattenNHWC())
        self.flat = c * h * w

    def dense(self, name: str, cfg: dict, w: dict[str, np.ndarray]) -> None:
        if self.flat is None:
            raise CheckpointError(
                f"{self.path}: layer {name!r}: Dense on an image (no Flatten before it)"
            )
        kernel = w.get("kernel")
        if kernel is None or kernel.ndim != 2 or kernel.shape[0] != self.flat:
            got = None if kernel is None else kernel.shape
            raise CheckpointError(
                f"{self.path}: layer {name!r}: kernel {got} does not take the {self.flat} "
                "features before it: shapes do not chain"
            )
        lin = nn.Linear(kernel.shape[0], kernel.shape[1])
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(kernel.T.copy()))
            lin.bias.copy_(
                torch.from_numpy(w["bias"]) if "bias" in w else torch.zeros(kernel.shape[1])
            )
        self.add(lin)
        self.flat = kernel.shape[1]
        self.add(_activation(cfg.get("activation"), name))


def _keras1_config(cls: str, cfg: dict) -> tuple[str, dict]:
    """Keras 1's class and key names in Keras 2's spelling."""
    cls = _KERAS1_CLASSES.get(cls, cls)
    c = dict(cfg)
    if "nb_filter" in c:
        c.update(filters=c["nb_filter"], kernel_size=(c["nb_row"], c["nb_col"]))
    if "subsample" in c:
        c["strides"] = c["subsample"]
    if "border_mode" in c:
        c["padding"] = c["border_mode"]
    if "output_dim" in c:
        c["units"] = c["output_dim"]
    if "dim_ordering" in c and c["dim_ordering"] == "th":
        c["data_format"] = "channels_first"
    return cls, c


def _input_shape(layers: list[dict], path: Path) -> tuple[int, int, int]:
    for layer in layers[:2]:
        cfg = layer.get("config", {})
        shape = cfg.get("batch_input_shape") or cfg.get("batch_shape")
        if shape:
            if len(shape) != 4 or any(s is None for s in shape[1:]):
                raise CheckpointError(f"{path}: input shape {shape} is not a fixed (H, W, C) image")
            h, w, c = (int(s) for s in shape[1:])
            return c, h, w
    raise CheckpointError(f"{path}: the model does not say its input shape")


def _convert(layers: list[dict], root: Any, path: Path, normalize: str | None) -> tuple:
    b = _Builder(path, _input_shape(layers, path))
    input_shape = b.shape
    norm, notes, lambdas = Normalization(), [], 0
    for layer in layers:
        cls, cfg = _keras1_config(layer["class_name"], layer.get("config", {}))
        name = cfg.get("name") or layer.get("name") or cls
        w = _weights(root, name)
        if cls == "InputLayer" or cls in _DROPOUTS:
            continue
        if cls == "Lambda":
            lambdas += 1
            if lambdas > 1:
                raise CheckpointError(
                    f"{path}: a second Lambda layer {name!r}: its code cannot be run, and only one "
                    "(the normalisation) can be replaced"
                )
            norm, note = _lambda_normalization(cfg, normalize, name)
            notes += [note] if note else []
        elif cls == "Cropping2D":
            (t, bt), (left, r) = (_pair(v) for v in cfg["cropping"])
            c, h, wd = b.image(name)
            b.add(Crop2d(t, bt, left, r))
            b._set_image(name, c, h - t - bt, wd - left - r)
        elif cls == "Conv2D":
            b.conv(name, cfg, w)
        elif cls in ("MaxPooling2D", "AveragePooling2D"):
            b.pool(name, cfg, "max" if cls.startswith("Max") else "avg")
        elif cls == "BatchNormalization":
            b.batch_norm(name, cfg, w)
        elif cls == "Flatten":
            b.flatten()
        elif cls == "Dense":
            b.dense(name, cfg, w)
        elif cls == "Activation":
            b.add(_activation(cfg.get("activation"), name))
        elif cls in ("ReLU", "ELU", "LeakyReLU"):
            b.add(_activation_layer(cls, cfg))
        else:
            raise CheckpointError(f"{path}: layer {name!r} ({cls}) cannot be mapped onto torch")
    if b.flat != 1:
        raise CheckpointError(
            f"{path}: the model ends in {b.flat or b.shape} values, not one steering output"
        )
    if normalize is not None and lambdas == 0:
        norm = Normalization.parse(normalize)
    model = ChainNet(
        Affine(norm.scale, norm.offset), nn.Sequential(*b.features), nn.Sequential(*b.head)
    )
    return model.eval(), input_shape, norm, notes


def _activation_layer(cls: str, cfg: dict) -> nn.Module:
    if cls == "LeakyReLU":
        return nn.LeakyReLU(float(cfg.get("negative_slope", cfg.get("alpha", 0.3))))
    if cls == "ELU":
        return nn.ELU(float(cfg.get("alpha", 1.0)))
    return nn.ReLU()


def load_keras_h5(path: str | os.PathLike, normalize: str | None = None) -> KerasImport:
    """Read a Keras `.h5` model file as a torch module; see the module docstring."""
    import h5py

    p = Path(path)
    try:
        f = h5py.File(p, "r")
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{p}: not an HDF5 file ({e})") from None
    with f:
        if "model_config" not in f.attrs:
            raise CheckpointError(f"{p}: an HDF5 file without a Keras model_config (weights only?)")
        try:
            config = json.loads(_attr_text(f.attrs["model_config"]))
        except json.JSONDecodeError as e:
            raise CheckpointError(f"{p}: model_config is not JSON ({e})") from None
        layers = _layer_list(config, p)
        root = f["model_weights"] if "model_weights" in f else f
        version = _attr_text(f.attrs.get("keras_version", "unknown"))
        try:
            model, shape, norm, notes = _convert(layers, root, p, normalize)
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, CheckpointError):
                raise
            raise CheckpointError(
                f"{p}: cannot read the Keras layers ({type(e).__name__}: {e})"
            ) from None
    return KerasImport(model, shape, norm, version, notes)
