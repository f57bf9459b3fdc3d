"""The names and defaults the command line offers, free of heavy imports so `pilotnet --help` and
`pilotnet info` start without loading torch (about 2 s here). The modules that use them import
them from here, so each value is written once."""

from __future__ import annotations

# pilotnet.model.checkpoint: the --model value for a seeded random PilotNet (try the tools, no model).
UNTRAINED = "untrained"
UNTRAINED_SEED = 0

# pilotnet.explain.saliency
METHODS = ("visualbackprop", "gradient", "gradcam", "integrated_gradients")
DEFAULT_METHOD = "visualbackprop"

# pilotnet.explain.shift
FILLS = ("inpaint", "original", "black")
AXES = ("x", "y")
DEFAULT_CLASS1_SHARE = 0.25  # share of the ROI that the default threshold makes Class 1
DEFAULT_DILATION_PX = 30  # the paper's dilation, in camera-frame pixels
