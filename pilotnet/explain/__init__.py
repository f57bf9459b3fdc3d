"""What the network looks at, and whether that is what steers it.

`methods` holds the saliency methods as classes built once per model and called per batch
(`attribute(x, sign)` gives every method's `SaliencyResult`: a mask of the network's input size),
and the registry that names each method and its label. The algorithms: `visualbackprop`, the
paper's method (averaged feature maps, ones-weight deconvolution, intermediate masks, final mask),
and `saliency`, the comparison methods (input gradient, Grad-CAM, integrated gradients); `hooks`
collects layer outputs for them. `shift` is the paper's Class 1 / Class 2 shift test with its
fidelity score; `figures` draws the paper's figures as PNG, SVG or PDF."""

from __future__ import annotations

from pilotnet._lazy import lazy_exports

_EXPORTS = {
    "visual_backprop": "pilotnet.explain.visualbackprop",
    "VisualBackPropResult": "pilotnet.explain.visualbackprop",
    "compute_saliency": "pilotnet.explain.methods",
    "REGISTRY": "pilotnet.explain.methods",
    "LABELS": "pilotnet.explain.methods",
    "MethodSpec": "pilotnet.explain.methods",
    "SaliencyMethod": "pilotnet.explain.methods",
    "method_spec": "pilotnet.explain.methods",
    "SaliencyResult": "pilotnet.explain.saliency",
    "METHODS": "pilotnet.options",
    "shift_test": "pilotnet.explain.shift",
    "ShiftTestResult": "pilotnet.explain.shift",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
__all__ = sorted(_EXPORTS)
