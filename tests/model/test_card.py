"""Model cards: a user's preprocessing and output unit, read from TOML and applied to frames."""

import math
import re

import numpy as np
import pytest
import tomllib

from pilotnet import Roi, to_network_input
from pilotnet.logs.vehicle import Vehicle, steering_wheel_to_inverse_radius
from pilotnet.model.card import (
    CardError,
    InputSpec,
    ModelCard,
    OutputSpec,
    card_beside,
    prepare_input,
    read_card,
)

RALLY_TOML = """
[input]
crop = [0.15625, 0.4718543046357616, 0.6875, 0.2847682119205298]
size = [68, 264]
colour = "RGB"

[output]
unit = "steering_wheel_deg"
wheelbase_m = 2.7
steering_ratio = 15.0
"""


def frame(h: int = 360, w: int = 640) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_the_default_card_prepares_frames_exactly_as_pilotnet_does():
    f = frame()
    np.testing.assert_array_equal(prepare_input(f, InputSpec()), to_network_input(f, Roi()).numpy())


def test_crop_size_and_colour_order_follow_the_card():
    f = frame(100, 200)
    spec = InputSpec(crop=Roi(0.5, 0.0, 0.5, 0.5), size=(50, 100), colour="BGR")
    x = prepare_input(f, spec)
    assert x.shape == (1, 3, 50, 100)
    np.testing.assert_array_equal(x[0].transpose(1, 2, 0), f[:50, 100:, ::-1])  # same size: a copy


def test_a_toml_card_beside_the_weights_is_found_and_read(tmp_path):
    (tmp_path / "model.toml").write_text(RALLY_TOML)
    weights = tmp_path / "nvidia-v2.pt"
    weights.write_bytes(b"")
    assert card_beside(weights) == tmp_path / "model.toml"
    card = read_card(card_beside(weights))
    assert card.input.size == (68, 264) and card.input.colour == "RGB"
    assert card.output.unit == "steering_wheel_deg"
    assert ModelCard.from_dict(tomllib.loads(card.to_toml())) == card


def test_outputs_become_inverse_radius_through_the_bicycle_model():
    assert OutputSpec("1/m").to_inverse_radius(0.01) == pytest.approx(0.01)
    # road wheel 5 deg, wheelbase 2.5 m: 1/r = tan(5 deg) / 2.5
    assert OutputSpec("road_wheel_deg", wheelbase_m=2.5).to_inverse_radius(5.0) == pytest.approx(
        math.tan(math.radians(5.0)) / 2.5
    )
    # normalised 0.4 with 25 deg full scale = 10 deg at the road wheel
    norm = OutputSpec("normalized", full_scale_deg=25.0, wheelbase_m=2.0)
    assert norm.to_inverse_radius(0.4) == pytest.approx(math.tan(math.radians(10.0)) / 2.0)
    sw = OutputSpec("steering_wheel_rad", wheelbase_m=2.85, steering_ratio=14.8)
    assert sw.to_inverse_radius(1.0) == pytest.approx(
        steering_wheel_to_inverse_radius(1.0, Vehicle(2.85, 14.8))
    )
    assert "normalised steering, 1.0 = 25 deg" in norm.describe()


@pytest.mark.parametrize(
    "text, message",
    [
        ('[input]\ncolour = "HSV"', "colour 'HSV' is not one of RGB, BGR, YUV"),
        ("[input]\nsize = [0, 10]", "input size 0x10"),
        ("[input]\nscale = 2", "unknown keys scale"),
        ('[output]\nunit = "normalized"', "needs full_scale_deg"),
        ('[output]\nunit = "mph"', "output unit 'mph'"),
        ('[input]\nnormalize = "log(x)"', "normalisation 'log(x)'"),
        ("[input]\ncrop = [0.5, 0.5, 0.9, 0.9]", "does not lie inside the frame"),
        ("[input\n", "not a readable TOML model card"),
    ],
)
def test_bad_cards_name_the_file_and_the_field(tmp_path, text, message):
    p = tmp_path / "model.toml"
    p.write_text(text)
    with pytest.raises(CardError, match=re.escape(str(p)) + ".*" + re.escape(message)):
        read_card(p)
