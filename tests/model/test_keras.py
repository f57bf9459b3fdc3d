"""Keras .h5 files, written by Keras itself, read as torch modules without TensorFlow."""

import os
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from pilotnet.errors import CheckpointError
from pilotnet.model.keras import Normalization, load_keras_h5

os.environ.setdefault("KERAS_BACKEND", "torch")
keras = pytest.importorskip("keras")
layers = keras.layers

SHARED_H5 = (
    Path(__file__).resolve().parents[2].parent / "shared/data/keras-behavioral-cloning/model.h5"
)


def nchw(x_nhwc: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x_nhwc.transpose(0, 3, 1, 2)))


def save(model, tmp_path: Path, name: str = "m.h5") -> Path:
    path = tmp_path / name
    model.save(path)
    return path


def assert_same_output(
    model, path: Path, shape: tuple[int, int, int], keras_input=lambda x: x, **kw
) -> None:
    """The converted model's output equals Keras's on the same images (rel. error <= 1e-4).

    `keras_input` is what the data pipeline did before Keras saw the pixels (for models whose
    normalisation is not a Lambda layer inside them).
    """
    x = np.random.default_rng(0).uniform(0, 255, (4, *shape)).astype(np.float32)
    expected = np.asarray(model.predict(keras_input(x), verbose=0), np.float64).reshape(-1)
    got = load_keras_h5(path, **kw).model(nchw(x)).detach().double().numpy().reshape(-1)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4 * scale)


def test_a_pilotnet_like_model_with_every_supported_layer(tmp_path):
    """Lambda, Cropping2D, same/valid strided convs, ELU, BatchNorm, pooling, LeakyReLU, Dropout."""
    keras.utils.set_random_seed(0)
    m = keras.Sequential(
        [
            keras.Input((40, 64, 3)),
            layers.Lambda(lambda x: x / 127.5 - 1.0),
            layers.Cropping2D(((6, 2), (1, 3))),
            layers.Conv2D(8, 5, strides=2, padding="same", activation="elu"),
            layers.BatchNormalization(),
            layers.Conv2D(12, 3, strides=2, activation="relu"),
            layers.MaxPooling2D(2),
            layers.Conv2D(16, 3, padding="same"),
            layers.LeakyReLU(0.2),
            layers.AveragePooling2D((1, 2)),
            layers.Dropout(0.3),
            layers.Flatten(),
            layers.Dense(10, activation="elu"),
            layers.BatchNormalization(),
            layers.Dense(1),
        ]
    )
    # Move the batch-norm statistics off their initial values so that using them is tested.
    for layer in m.layers:
        if isinstance(layer, layers.BatchNormalization):
            n = layer.moving_mean.shape[0]
            layer.moving_mean.assign(np.linspace(-0.5, 0.5, n).astype("float32"))
            layer.moving_variance.assign(np.linspace(0.5, 2.0, n).astype("float32"))
    path = save(m, tmp_path)
    assert_same_output(m, path, (40, 64, 3))
    imp = load_keras_h5(path)
    assert imp.input_shape == (3, 40, 64)
    assert imp.normalization.text == "x/127.5-1"
    assert any("assumed normalisation x/127.5-1" in n for n in imp.notes)


@pytest.mark.parametrize("size", [(64, 64), (66, 200), (160, 320)])
def test_input_sizes_and_odd_same_padding(tmp_path, size):
    """TensorFlow's 'same' padding puts the odd pixel at the bottom and right."""
    keras.utils.set_random_seed(1)
    h, w = size
    m = keras.Sequential(
        [
            keras.Input((h, w, 3)),
            layers.Conv2D(4, 4, strides=2, padding="same", activation="relu"),
            layers.Conv2D(4, 3, strides=3, padding="same", activation="relu"),
            layers.Flatten(),
            layers.Dense(1),
        ]
    )
    assert_same_output(m, save(m, tmp_path), (h, w, 3))


def test_a_functional_chain_with_activation_layers(tmp_path):
    keras.utils.set_random_seed(2)
    inp = keras.Input((32, 48, 3))
    x = layers.Conv2D(6, 3, strides=2)(inp)
    x = layers.Activation("elu")(x)
    x = layers.Conv2D(6, 3)(x)
    x = layers.ReLU()(x)
    x = layers.Flatten()(x)
    out = layers.Dense(1, activation="tanh")(layers.Dense(8, activation="relu")(x))
    m = keras.Model(inp, out)
    # Normalised by the data pipeline, not inside the model: --normalize says how.
    assert_same_output(
        m, save(m, tmp_path), (32, 48, 3), lambda x: x / 255 - 0.5, normalize="x/255-0.5"
    )


def test_flatten_follows_keras_nhwc_order_by_hand(tmp_path):
    """A 1x1 conv copying the channels, then one dense unit whose weights number the positions.

    Input 1x2 pixels, 2 channels after the conv: Keras flattens (h, w, c) as
    [p0c0, p0c1, p1c0, p1c1]; dense weights [1, 10, 100, 1000] read that order.
    """
    m = keras.Sequential(
        [keras.Input((1, 2, 3)), layers.Conv2D(2, 1), layers.Flatten(), layers.Dense(1)]
    )
    conv_w = np.zeros((1, 1, 3, 2), np.float32)
    conv_w[0, 0, 0, 0] = 1.0  # channel 0 = R
    conv_w[0, 0, 1, 1] = 1.0  # channel 1 = G
    m.layers[0].set_weights([conv_w, np.zeros(2, np.float32)])
    m.layers[2].set_weights(
        [np.array([[1], [10], [100], [1000]], np.float32), np.zeros(1, np.float32)]
    )
    x = np.array([[[[1, 2, 0], [3, 4, 0]]]], np.float32)  # pixel 0 = (1, 2), pixel 1 = (3, 4)
    out = load_keras_h5(save(m, tmp_path), normalize="none").model(nchw(x))
    assert float(out) == pytest.approx(1 * 1 + 2 * 10 + 3 * 100 + 4 * 1000)


def numpy_keras_forward(path: Path, x: np.ndarray) -> np.ndarray:
    """An independent reading of the shared file: NHWC convs by sliding windows, ELU, NHWC flatten."""
    f = h5py.File(path, "r")
    g = f["model_weights"]

    def w(name):
        return g[name][name]["kernel:0"][()], g[name][name]["bias:0"][()]

    a = x / 127.5 - 1.0
    for i, stride in zip(range(1, 6), (2, 2, 2, 1, 1), strict=True):
        k, b = w(f"conv2d_{i}")
        win = np.lib.stride_tricks.sliding_window_view(a, k.shape[:2], axis=(1, 2))
        win = win[:, ::stride, ::stride]  # (B, H', W', C, kh, kw)
        a = np.einsum("bhwcij,ijco->bhwo", win, k) + b
        a = np.where(a > 0, a, np.expm1(a))
    a = a.reshape(len(a), -1)
    for i in range(1, 5):
        k, b = w(f"dense_{i}")
        a = a @ k + b
        if i < 4:
            a = np.where(a > 0, a, np.expm1(a))
    return a.reshape(-1)


@pytest.mark.skipif(
    not SHARED_H5.exists(), reason="needs ../shared/data (the third-party Keras model)"
)
def test_the_shared_keras_2_model_matches_an_independent_numpy_forward():
    imp = load_keras_h5(SHARED_H5)
    assert imp.keras_version == "2.2.4" and imp.input_shape == (3, 68, 204)
    assert imp.normalization.text == "x/127.5-1"  # read from the Lambda's constants
    assert len([m for m in imp.model.features if isinstance(m, torch.nn.Conv2d)]) == 5
    x = np.random.default_rng(3).uniform(0, 255, (2, 68, 204, 3))
    got = imp.model(nchw(x.astype(np.float32))).detach().double().numpy().reshape(-1)
    np.testing.assert_allclose(got, numpy_keras_forward(SHARED_H5, x), rtol=1e-4, atol=1e-6)


def test_normalisation_formulas_parse():
    assert Normalization.parse("x/255-0.5").scale == pytest.approx(1 / 255)
    assert Normalization.parse("x/255-0.5").offset == pytest.approx(-0.5)
    n = Normalization.parse("(x-128)/64")
    assert 128 * n.scale + n.offset == pytest.approx(0.0)
    assert Normalization.parse("none").scale == 1.0
    with pytest.raises(ValueError, match="not one of"):
        Normalization.parse("log(x)")


def test_wrong_files_get_one_line_naming_the_file_and_the_problem(tmp_path):
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(CheckpointError, match="not an HDF5 file"):
        load_keras_h5(text)
    weights_only = tmp_path / "weights.h5"
    with h5py.File(weights_only, "w") as f:
        f.create_dataset("x", data=np.zeros(3))
    with pytest.raises(CheckpointError, match="without a Keras model_config"):
        load_keras_h5(weights_only)
    m = keras.Sequential(
        [keras.Input((8, 8, 3)), layers.Conv2D(2, 3), layers.Flatten(), layers.Dense(3)]
    )
    with pytest.raises(CheckpointError, match="3 values, not one steering output"):
        load_keras_h5(save(m, tmp_path, "three.h5"))
    m = keras.Sequential(
        [
            keras.Input((8, 8, 3)),
            layers.Conv2D(2, 3),
            layers.UpSampling2D(),
            layers.Flatten(),
            layers.Dense(1),
        ]
    )
    with pytest.raises(
        CheckpointError, match=r"'up_sampling2d.*' \(UpSampling2D\) cannot be mapped"
    ):
        load_keras_h5(save(m, tmp_path, "up.h5"))
    two = keras.Sequential(
        [
            keras.Input((8, 8, 3)),
            layers.Lambda(lambda x: x / 255),
            layers.Lambda(lambda x: x * 2),
            layers.Flatten(),
            layers.Dense(1),
        ]
    )
    with pytest.raises(CheckpointError, match="second Lambda"):
        load_keras_h5(save(two, tmp_path, "two.h5"))
