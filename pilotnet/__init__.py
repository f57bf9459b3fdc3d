"""PilotNet and the tools to explain it: the network, VisualBackProp, the shift test, drive logs."""

from pilotnet.checkpoint import load_model, save_checkpoint
from pilotnet.errors import CheckpointError, PilotNetError, RecordingError
from pilotnet.model import PilotNet, PilotNetConfig, count_parameters
from pilotnet.preprocess import Roi, to_network_input
from pilotnet.recording_writer import RecordingWriter
from pilotnet.recordings import CorruptFrameError, Frame, Recording, open_recording
from pilotnet.saliency import METHODS, SaliencyResult, compute_saliency
from pilotnet.shift import ShiftTestResult, shift_test
from pilotnet.visualbackprop import VisualBackPropResult, visual_backprop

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
