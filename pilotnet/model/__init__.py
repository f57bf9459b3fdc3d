"""The network and what it needs to run on a camera frame.

`network` is PilotNet as published (a fixed normaliser, 5 conv layers, fully connected layers
100-50-10-1, a 66x200 YUV input, the inverse turning radius out); `checkpoint` writes and reads
one-file checkpoints that carry the weights, the model's arguments and its preprocessing;
`preprocess` crops the region of interest (`roi`), resizes it and converts RGB to YUV, and maps
masks back onto the frame. Names are imported on first use, so reading a ROI needs no torch.
"""

from __future__ import annotations

from pilotnet._lazy import lazy_exports

_EXPORTS = {
    "PilotNet": "pilotnet.model.network",
    "PilotNetConfig": "pilotnet.model.network",
    "count_parameters": "pilotnet.model.network",
    "load_model": "pilotnet.model.checkpoint",
    "load_checkpoint": "pilotnet.model.checkpoint",
    "save_checkpoint": "pilotnet.model.checkpoint",
    "Roi": "pilotnet.model.roi",
    "to_network_input": "pilotnet.model.preprocess",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
__all__ = sorted(_EXPORTS)
