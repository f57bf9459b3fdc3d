"""Draw rally-estonia-visualbackprop.png: VisualBackProp of the Rally Estonia PilotNet on its frame.

python docs/figures/rally_figure.py   # needs ../shared/data/rally-estonia-pilotnet
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from matplotlib.figure import Figure

from pilotnet import visual_backprop
from pilotnet.model.state_dict import load_state_dict_model

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1].parent / "shared/data/rally-estonia-pilotnet"
BOX = (300, 1620, 570, 914)  # their NvidiaCropWide on the 1920x1208 frame: x0, x1, y0, y1


def main() -> None:
    model = load_state_dict_model(
        DATA / "nvidia-v2.pt", activation="leaky_relu", input_size=(68, 264)
    ).model
    rgb = cv2.cvtColor(cv2.imread(str(DATA / "frame-with-overlay.png")), cv2.COLOR_BGR2RGB)
    s = rgb.shape[1] / 1920  # the shared PNG is the frame scaled by 0.568
    x0, x1, y0, y1 = (round(v * s) for v in BOX)
    crop = cv2.resize(rgb[y0:y1, x0:x1], (264, 68), interpolation=cv2.INTER_AREA)
    x = torch.from_numpy(crop.transpose(2, 0, 1).copy()).float()[None]  # (1, 3, 68, 264) RGB
    mask = visual_backprop(model, x).mask[0, 0].numpy()[..., None]
    lit = (crop * (1 - 0.7 * mask) + np.array([0, 255, 0]) * 0.7 * mask).clip(0, 255)
    framed = cv2.rectangle(rgb.copy(), (x0, y0), (x1, y1), (0, 255, 0), 3)
    fig = Figure(figsize=(9, 6.2), dpi=120, layout="constrained")
    titles = (
        "Rally Estonia camera frame, the network's crop in green",
        "network input (68x264 RGB)",
        "VisualBackProp mask (green) of their trained PilotNet (BatchNorm, LeakyReLU)",
    )
    for ax, img, title in zip(
        fig.subplots(3, 1), (framed, crop, lit.astype(np.uint8)), titles, strict=True
    ):
        ax.imshow(img)
        ax.set_title(title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.savefig(HERE / "rally-estonia-visualbackprop.png")


if __name__ == "__main__":
    main()
