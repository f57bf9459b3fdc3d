"""The library's user-facing errors: one base class, messages that name the file and the problem."""

from __future__ import annotations


class PilotNetError(Exception):
    """Base of every error the library raises for bad input (files, arguments, checkpoints)."""


class CheckpointError(PilotNetError):
    """A file is not a PilotNet checkpoint, or holds another architecture."""


class RecordingError(PilotNetError):
    """A drive log cannot be read: missing, empty, foreign, truncated beyond use, or corrupt."""
