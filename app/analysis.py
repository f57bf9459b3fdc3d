"""What the explorer computes for one camera frame: prediction, saliency mask, VisualBackProp levels.

One `Analyzer` per browser tab owns its own copy of the model, so no tab ever waits on another's
module (VisualBackProp itself is safe to share: PilotNet hands over its maps without hooks, and
hooks on other chains keep only the calling thread's maps).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from pilotnet.explain.visualbackprop import VisualBackPropResult, level_names, visual_backprop
from pilotnet.model.preprocess import Roi, crop_resize, mask_to_frame, roi_to_network_input
from pilotnet.model.steering import input_spec
from pilotnet.options import DEFAULT_METHOD, Method


@dataclass
class FrameAnalysis:
    """The network's view of one frame (all arrays numpy, masks in [0, 1])."""

    frame: np.ndarray  # uint8 (H, W, 3) RGB camera frame
    roi: Roi
    roi_rgb: np.ndarray  # uint8 (66, 200, 3) what the network sees, still RGB
    x: torch.Tensor  # float (1, 3, 66, 200) YUV network input
    prediction: float  # 1/m
    method: Method
    mask: np.ndarray  # float (66, 200) saliency of `method`
    vbp: VisualBackPropResult  # levels for the Figure 3 panel (always VisualBackProp)
    level_names: tuple[str, ...] = ()  # of vbp's levels, lowest first: conv1, ..., pool1, ...

    @cached_property
    def mask_frame(self) -> np.ndarray:
        """float (H, W): the mask mapped back onto the camera frame (computed when first used:
        the monitor maps it at display size itself, so playback never pays for this one)."""
        h, w = self.frame.shape[:2]
        return mask_to_frame(self.mask, self.roi, w, h)

    @property
    def nbytes(self) -> int:
        """Bytes of the arrays it holds, `mask_frame` counted whether it is computed yet or not
        (what a cached analysis may grow to)."""
        h, w = self.frame.shape[:2]
        tensors = [
            self.x,
            self.vbp.mask,
            self.vbp.output,
            *self.vbp.averaged,
            *self.vbp.intermediate,
        ]
        arrays = self.frame.nbytes + self.roi_rgb.nbytes + self.mask.nbytes + 4 * h * w
        distinct = {id(t): t for t in tensors}.values()  # the top level's map is its own mask
        return arrays + sum(t.element_size() * t.nelement() for t in distinct)


class Analyzer:
    """Runs the model and a saliency method on frames; not shared between threads."""

    def __init__(self, model: torch.nn.Module):
        self.model = copy.deepcopy(model).eval()
        self.roi: Roi = getattr(model, "roi", Roi())
        self.spec = input_spec(model)  # the crop size and colour the model takes
        self.level_names = level_names(model)

    def predict(self, x: torch.Tensor) -> np.ndarray:
        """(B, 3, 66, 200) network input -> (B,) steering in 1/m."""
        with torch.no_grad():
            return self.model(x)[:, 0].numpy().astype(np.float64)

    def analyse(
        self, frame: np.ndarray, roi: Roi, method: Method = DEFAULT_METHOD
    ) -> FrameAnalysis:
        # The ROI crop once (INTER_AREA shrinking is a third of this call), then YUV from it.
        roi_rgb = crop_resize(frame, roi, self.spec.size)  # (66, 200, 3) RGB
        x = roi_to_network_input(roi_rgb, self.spec.colour)  # (1, 3, 66, 200), as model_input
        vbp = visual_backprop(self.model, x)
        if method == DEFAULT_METHOD:
            mask = vbp.mask[0, 0].numpy()  # (66, 200)
        else:
            from pilotnet.explain.saliency import compute_saliency

            mask = compute_saliency(self.model, x, method).mask[0, 0].detach().numpy()
        return FrameAnalysis(
            frame=frame,
            roi=roi,
            roi_rgb=roi_rgb,
            x=x,
            prediction=float(vbp.output[0, 0]),
            method=method,
            mask=mask.astype(np.float32),
            vbp=vbp,
            level_names=self.level_names,
        )
