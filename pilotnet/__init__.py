"""PilotNet and the tools to explain it: the network, VisualBackProp, the shift test, drive logs.

Names are imported on first use (PEP 562), so `pilotnet info` or a log reader does not pay for
torch, and `import pilotnet` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "load_model": "pilotnet.checkpoint",
    "save_checkpoint": "pilotnet.checkpoint",
    "CheckpointError": "pilotnet.errors",
    "PilotNetError": "pilotnet.errors",
    "RecordingError": "pilotnet.errors",
    "PilotNet": "pilotnet.model",
    "PilotNetConfig": "pilotnet.model",
    "count_parameters": "pilotnet.model",
    "Roi": "pilotnet.preprocess",
    "to_network_input": "pilotnet.preprocess",
    "RecordingWriter": "pilotnet.recording_writer",
    "CorruptFrameError": "pilotnet.recordings",
    "Frame": "pilotnet.recordings",
    "Recording": "pilotnet.recordings",
    "open_recording": "pilotnet.recordings",
    "METHODS": "pilotnet.saliency",
    "SaliencyResult": "pilotnet.saliency",
    "compute_saliency": "pilotnet.saliency",
    "ShiftTestResult": "pilotnet.shift",
    "shift_test": "pilotnet.shift",
    "VisualBackPropResult": "pilotnet.visualbackprop",
    "visual_backprop": "pilotnet.visualbackprop",
}

if TYPE_CHECKING:
    from pilotnet.checkpoint import load_model, save_checkpoint
    from pilotnet.errors import CheckpointError, PilotNetError, RecordingError
    from pilotnet.model import PilotNet, PilotNetConfig, count_parameters
    from pilotnet.preprocess import Roi, to_network_input
    from pilotnet.recording_writer import RecordingWriter
    from pilotnet.recordings import CorruptFrameError, Frame, Recording, open_recording
    from pilotnet.saliency import METHODS, SaliencyResult, compute_saliency
    from pilotnet.shift import ShiftTestResult, shift_test
    from pilotnet.visualbackprop import VisualBackPropResult, visual_backprop


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'pilotnet' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + list(_EXPORTS))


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
