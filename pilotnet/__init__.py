"""PilotNet and the tools to explain it: the network, VisualBackProp, the shift test, drive logs.

Names are imported on first use (PEP 562), so `pilotnet info` or a log reader does not pay for
torch, and `import pilotnet` stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pilotnet._lazy import lazy_exports

_EXPORTS = {
    "load_model": "pilotnet.model.checkpoint",
    "save_checkpoint": "pilotnet.model.checkpoint",
    "CheckpointError": "pilotnet.errors",
    "PilotNetError": "pilotnet.errors",
    "RecordingError": "pilotnet.errors",
    "PilotNet": "pilotnet.model.network",
    "PilotNetConfig": "pilotnet.model.network",
    "count_parameters": "pilotnet.model.network",
    "Roi": "pilotnet.model.roi",
    "to_network_input": "pilotnet.model.preprocess",
    "RecordingWriter": "pilotnet.logs.writer",
    "CorruptFrameError": "pilotnet.logs.reader",
    "Frame": "pilotnet.logs.reader",
    "Recording": "pilotnet.logs.reader",
    "open_recording": "pilotnet.logs.reader",
    "METHODS": "pilotnet.options",
    "SaliencyResult": "pilotnet.explain.saliency",
    "compute_saliency": "pilotnet.explain.methods",
    "ShiftTestResult": "pilotnet.explain.shift",
    "shift_test": "pilotnet.explain.shift",
    "VisualBackPropResult": "pilotnet.explain.visualbackprop",
    "visual_backprop": "pilotnet.explain.visualbackprop",
}

if TYPE_CHECKING:
    from pilotnet.errors import CheckpointError, PilotNetError, RecordingError
    from pilotnet.explain.methods import compute_saliency
    from pilotnet.explain.saliency import SaliencyResult
    from pilotnet.explain.shift import ShiftTestResult, shift_test
    from pilotnet.explain.visualbackprop import VisualBackPropResult, visual_backprop
    from pilotnet.logs.reader import CorruptFrameError, Frame, Recording, open_recording
    from pilotnet.logs.writer import RecordingWriter
    from pilotnet.model.checkpoint import load_model, save_checkpoint
    from pilotnet.model.network import PilotNet, PilotNetConfig, count_parameters
    from pilotnet.model.preprocess import to_network_input
    from pilotnet.model.roi import Roi
    from pilotnet.options import METHODS


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())

__all__ = [
    "CheckpointError",
    "METHODS",
    "CorruptFrameError",
    "Frame",
    "PilotNet",
    "PilotNetConfig",
    "PilotNetError",
    "Recording",
    "RecordingError",
    "RecordingWriter",
    "Roi",
    "SaliencyResult",
    "ShiftTestResult",
    "VisualBackPropResult",
    "compute_saliency",
    "count_parameters",
    "load_model",
    "open_recording",
    "save_checkpoint",
    "shift_test",
    "to_network_input",
    "visual_backprop",
]
