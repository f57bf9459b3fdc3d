"""Atomic file writes: the output goes to a temporary file beside the target and is renamed onto it.

A failure at any point leaves the target as it was (the user's file is never half-written), and
the finished file gets the permissions any new file gets there (tempfile.mkstemp's are 0600, too
private for a log, a figure or a checkpoint that others read).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temporary_beside(path: Path, suffix: str = ".tmp") -> Path:
    """A new empty file in `path`'s folder, named after it, with ordinary permissions."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return Path(tmp)


def write_atomically(path: Path, write: Callable[[Path], None], suffix: str = ".tmp") -> Path:
    """Call `write(tmp)` to fill a temporary file, then rename it onto `path`.

    `suffix` is the temporary's extension, for writers that choose the format by it (cv2.imwrite).
    """
    tmp = temporary_beside(path, suffix)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
