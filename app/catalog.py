"""The recordings the server was given: find them, describe them, and keep user ROIs in sidecars.

The server reads only the files and folders named on its command line. A folder contributes the
`.mcap` files inside it (and its subfolders), hidden files excluded (a writer's temporary files
start with a dot). A user's ROI for a log that carries none is kept next to the log in
`<log>.roi.json`, written atomically; the log itself is never modified.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pilotnet.atomic import write_atomically
from pilotnet.errors import PilotNetError, RecordingError
from pilotnet.model.roi import Roi

SIDECAR_SUFFIX = ".roi.json"


@dataclass
class RecordingInfo:
    """One entry of the recordings list; `error` is set when the file could not be opened."""

    path: Path
    name: str
    frames: int = 0
    duration_s: float = 0.0
    has_steering: bool = False
    log_roi: Roi | None = None  # the ROI the log's metadata carries
    error: str | None = None

    def label(self) -> str:
        return f"{self.name} (unreadable)" if self.error else self.name


def find_recordings(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """The `.mcap` files among `paths` (files as given, folders searched), in a stable order."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found += sorted(
                f
                for f in p.rglob("*.mcap")
                if f.is_file() and not any(part.startswith(".") for part in f.relative_to(p).parts)
            )
        else:
            found.append(p)  # a missing or foreign file is listed and reported when opened
    unique: dict[Path, None] = {}
    for f in found:
        unique.setdefault(f.resolve(), None)
    return list(unique)


def describe(path: Path) -> RecordingInfo:
    """Open a log just long enough to read its size, duration, steering and ROI."""
    from pilotnet.logs.reader import open_recording

    info = RecordingInfo(path=path, name=path.name)
    try:
        with open_recording(path) as rec:
            info.frames = len(rec)
            info.duration_s = float(rec.duration_s)
            info.has_steering = rec.steering_topic is not None
            info.log_roi = rec.roi
    except (PilotNetError, OSError) as e:
        info.error = str(e) if isinstance(e, PilotNetError) else f"{path}: {e.strerror or e}"
    return info


def build_catalog(paths: Sequence[str | os.PathLike]) -> list[RecordingInfo]:
    infos = [describe(p) for p in find_recordings(paths)]
    # Two logs of the same name in different folders get their parent folder in the label.
    names = [i.name for i in infos]
    for i in infos:
        if names.count(i.name) > 1:
            i.name = f"{i.path.parent.name}/{i.path.name}"
    return infos


def sidecar_path(log: Path) -> Path:
    return log.with_name(log.name + SIDECAR_SUFFIX)


def read_sidecar_roi(log: Path) -> Roi | None:
    """The user's ROI for `log`, or None when there is no sidecar; a bad sidecar is an error."""
    side = sidecar_path(log)
    if not side.exists():
        return None
    try:
        d = json.loads(side.read_text())
        return Roi(**{k: float(d["roi"][k]) for k in ("left", "top", "width", "height")})
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise RecordingError(f"{side}: not a ROI sidecar ({e})") from None


def write_sidecar_roi(log: Path, roi: Roi) -> Path:
    """Save the user's ROI next to the log (temporary file, then rename)."""
    side = sidecar_path(log)
    blob = {"format": "pilotnet-roi", "version": 1, "log": log.name, "roi": roi.to_dict()}
    return write_atomically(side, lambda tmp: tmp.write_text(json.dumps(blob, indent=2)))
