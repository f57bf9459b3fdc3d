"""Ground-truth classes of the road world: one id per pixel, the same list in every recording.

The label image is uint8 (H, W) with these ids (stored as a mono8 PNG on its own topic):

    0 road          asphalt of the carriageway, including lanes not driven in
    1 lane_marking  painted lines along the road: edge lines, lane dividers, centre lines
    2 road_edge     where the carriageway ends: a curb, a gravel shoulder, or for a grass edge the
                    0.5 m band where asphalt meets grass
    3 vehicle       cars (parked, ahead, oncoming) and the construction vehicle
    4 vegetation    trees, bushes and the distant tree line (3-D plants, not lawn)
    5 crosswalk     transverse crosswalk stripes painted across the road
    6 sky           sky
    7 other         everything else: lawn and fields beyond the edge, sidewalks, far haze
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Label(IntEnum):
    """Class id of a pixel in a label image."""

    ROAD = 0
    LANE_MARKING = 1
    ROAD_EDGE = 2
    VEHICLE = 3
    VEGETATION = 4
    CROSSWALK = 5
    SKY = 6
    OTHER = 7


CLASS_NAMES: tuple[str, ...] = tuple(label.name.lower() for label in Label)

# Display colours (RGB) for a colourised label image; chosen to be told apart at a glance.
PALETTE = np.array(
    [
        [128, 64, 128],  # road: purple, as in Cityscapes
        [255, 255, 255],  # lane_marking
        [244, 160, 35],  # road_edge
        [0, 0, 200],  # vehicle
        [40, 160, 40],  # vegetation
        [255, 40, 200],  # crosswalk
        [110, 180, 250],  # sky
        [90, 90, 60],  # other
    ],
    np.uint8,
)


def colorize(labels: np.ndarray) -> np.ndarray:
    """uint8 (H, W) class ids -> uint8 (H, W, 3) RGB picture of the classes."""
    return PALETTE[np.clip(labels, 0, len(PALETTE) - 1)]


def class_shares(labels: np.ndarray) -> np.ndarray:
    """Fraction of the pixels of each class, float (8,), summing to 1."""
    counts = np.bincount(labels.ravel(), minlength=len(Label))[: len(Label)]
    return counts / max(1, labels.size)


def metadata() -> dict:
    """The class list as it goes into a recording's metadata: {"0": "road", ...}."""
    return {str(int(label)): label.name.lower() for label in Label}
