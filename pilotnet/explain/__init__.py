"""What the network looks at, and whether that is what steers it.

`visualbackprop` is the paper's method (averaged feature maps, ones-weight deconvolution,
intermediate masks, final mask); `saliency` holds the comparison methods (input gradient,
Grad-CAM, integrated gradients) and the registry that names every method; `shift` is the paper's
Class 1 / Class 2 shift test with its fidelity score; `figures` draws the paper's figures as
PNG, SVG or PDF. Every method returns a mask of the network's input size.
"""

from __future__ import annotations

from pilotnet._lazy import lazy_exports

_EXPORTS = {
    "visual_backprop": "pilotnet.explain.visualbackprop",
    "VisualBackPropResult": "pilotnet.explain.visualbackprop",
    "compute_saliency": "pilotnet.explain.saliency",
    "SaliencyResult": "pilotnet.explain.saliency",
    "METHODS": "pilotnet.explain.saliency",
    "shift_test": "pilotnet.explain.shift",
    "ShiftTestResult": "pilotnet.explain.shift",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
__all__ = sorted(_EXPORTS)
