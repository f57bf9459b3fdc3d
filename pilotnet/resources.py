"""Files that ship inside the installed package (the model, the demo recordings, the GUI's assets)."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from pilotnet.errors import PilotNetError

__all__ = ["package_path"]


def package_path(package: str, *parts: str) -> Path:
    """The file or folder `parts` inside the installed `package`, as a real path on disk.

    importlib.resources finds it wherever the package was installed (a wheel in site-packages, an
    editable install whose data folders sit at the repository root); only an install the files
    cannot be read from as plain files, such as a zip archive, is refused.
    """
    found = files(package).joinpath(*parts)
    if not isinstance(found, Path):
        raise PilotNetError(
            f"{package}: installed as {type(found).__name__}, not as plain files; "
            "install the package with pip into a folder to use its bundled files"
        )
    return found
