"""The label classes: one documented list, shares counted right, a picture for every class."""

import numpy as np

from pilotnet.sim import labels
from pilotnet.sim.labels import CLASS_NAMES, PALETTE, Label, class_shares, colorize


def test_the_documented_classes_in_order():
    assert CLASS_NAMES == (
        "road",
        "lane_marking",
        "road_edge",
        "vehicle",
        "vegetation",
        "crosswalk",
        "sky",
        "other",
    )
    for i, name in enumerate(CLASS_NAMES):
        assert f"{i} {name}" in labels.__doc__  # the module docstring lists each id and name
    assert labels.metadata()["5"] == "crosswalk"


def test_class_shares_count_pixels():
    rng = np.random.default_rng(0)
    lab = rng.integers(0, len(Label), (37, 53)).astype(np.uint8)
    brute = [sum(int(v == k) for v in lab.ravel()) / lab.size for k in range(len(Label))]
    np.testing.assert_allclose(class_shares(lab), brute)


def test_every_class_has_its_own_colour():
    lab = np.arange(len(Label), dtype=np.uint8)[None]
    rgb = colorize(lab)
    assert rgb.shape == (1, len(Label), 3)
    assert len({tuple(c) for c in PALETTE}) == len(Label)
