"""Signed evidence on the monitor: what pushes the steering left (blue) and right (orange), for
the gradient methods, in place of the magnitude overlay (`pilotnet.explain.signed`)."""

from __future__ import annotations

import numpy as np
import torch

from app import draw
from app.analysis import FrameAnalysis
from pilotnet.explain.signed import signed_evidence, signed_overlay
from pilotnet.model.preprocess import mask_to_frame
from pilotnet.options import METHODS, Method

# VisualBackProp has no sign (its maps after ReLU are never negative); every other method does.
SIGNED_METHODS: tuple[Method, ...] = tuple(m for m in METHODS if m != "visualbackprop")
LABEL = "Signed evidence ({method}): blue pushes the steering left, orange right"


def shows_signed(method: Method, signed: bool) -> bool:
    """Whether the monitor shows signed evidence: asked for, and the method has a sign."""
    return signed and method in SIGNED_METHODS


def signed_row(a: FrameAnalysis, model: torch.nn.Module, width: int, gap: int = 8) -> np.ndarray:
    """The ROI and the whole frame with left and right evidence in two colours, laid out as the
    monitor's salient-objects row (`monitor.salient_row`)."""
    ev = signed_evidence(model, a.x, a.method)
    left, right = ev.left[0].astype(np.float32), ev.right[0].astype(np.float32)
    h, w = a.frame.shape[:2]
    nh, nw = a.roi_rgb.shape[:2]  # the network's input size (66x200 for PilotNet)
    rh = int((width - gap) / (nw / nh + w / h))
    rw = width - gap - int(round(rh * w / h))
    roi_img = draw.resize(signed_overlay(a.roi_rgb, left, right), rw, rh)
    fw = width - gap - rw
    frame = draw.resize(a.frame, fw, rh)
    full = signed_overlay(
        frame, mask_to_frame(left, a.roi, fw, rh), mask_to_frame(right, a.roi, fw, rh)
    )
    return np.concatenate([roi_img, draw.canvas(rh, gap), full], axis=1)
