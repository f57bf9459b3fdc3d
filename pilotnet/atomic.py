"""Atomic file writes: the output goes to a temporary file beside the target and is renamed onto it.

A failure at any point leaves the target as it was (the user's file is never half-written), and
the finished file gets the permissions any new file gets there (tempfile.mkstemp's are 0600, too
private for a log, a figure or a checkpoint that others read). Temporaries are named
`.TARGET.PID-XXXXXXXX.tmp[.ext]`, so that the next write into the same folder removes those a
killed writer left there (its process is gone, or the file is older than STALE_AFTER_S). An output
never replaces an input: `check_not_input` compares the files themselves, not their names.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from pilotnet.errors import PilotNetError

# A temporary older than this is taken for a leftover even if its writer's process id is alive
# again (ids are reused) or unknown (temporaries named before the id was part of the name).
STALE_AFTER_S = 6 * 3600


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _extension(suffix: str) -> str:
    """The extension a temporary keeps after '.tmp' (writers that choose the format by it)."""
    ext = suffix.removeprefix(".tmp")
    return ext if ext.startswith(".") else ""


# mkstemp's random part is 8 characters of [a-z0-9_]; the process id before it marks ours.
_TEMPORARY = re.compile(r"^\..+\.(\d+)-[a-z0-9_]{8}\.tmp(?:\.\w+)?$")


def _old_temporary_pattern(name: str) -> re.Pattern:
    """Temporaries of `name` as named before the process id was part of the name."""
    return re.compile(re.escape(f".{name}.") + r"[a-z0-9_]{8}\.tmp(?:\.\w+)?$")


def _writer_gone(pid: int) -> bool:
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # alive, another user's
        return False
    return False


def clean_stale_temporaries(path: Path, now: float | None = None) -> list[Path]:
    """Remove the temporaries that killed writers left in `path`'s folder; returns them.

    Ours (named with a process id) go when that process is gone or they are old; those of
    `path` named the older way (no process id) go only when old."""
    path = Path(path)
    old_style, now = _old_temporary_pattern(path.name), time.time() if now is None else now
    removed: list[Path] = []
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return removed
    for entry in entries:
        m = _TEMPORARY.match(entry.name)
        if m is None and not old_style.match(entry.name):
            continue
        try:
            old = now - entry.stat(follow_symlinks=False).st_mtime > STALE_AFTER_S
            if not (old or (m is not None and _writer_gone(int(m.group(1))))):
                continue
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path)
            else:
                os.unlink(entry.path)
            removed.append(Path(entry.path))
        except OSError:
            continue  # another writer's cleanup got there first, or not ours to remove
    return removed


def temporary_beside(path: Path, suffix: str = ".tmp") -> Path:
    """A new empty file in `path`'s folder, named after it, with ordinary permissions.

    `suffix` ('.mp4', '.tmp.mp4') is kept last for writers that choose the format by it.
    """
    clean_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.{os.getpid()}-", suffix=".tmp" + _extension(suffix), dir=path.parent
    )
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return Path(tmp)


def temporary_folder_beside(path: Path) -> Path:
    """A new empty folder beside `path`, named as temporaries are, with ordinary permissions."""
    clean_stale_temporaries(path)
    tmp = Path(
        tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}-", suffix=".tmp", dir=path.parent)
    )
    os.chmod(tmp, 0o777 & ~_umask())
    return tmp


def write_atomically(path: Path, write: Callable[[Path], object], suffix: str = ".tmp") -> Path:
    """Call `write(tmp)` to fill a temporary file, then rename it onto `path` (what it returns is
    ignored: `Path.write_text` and the like return a count).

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


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True when two paths name one file (also through links); by resolved name if one is missing."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def check_not_input(target: str | os.PathLike, inputs: Iterable[str | os.PathLike]) -> None:
    """PilotNetError when the output `target` is one of the inputs: an output never replaces one."""
    for source in inputs:
        if same_file(target, source):
            raise PilotNetError(
                f"{target}: is the input {source}; an output never replaces an input (choose another --out)"
            )
