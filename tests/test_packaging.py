"""The wheel: built from the tree, installed into a new environment, it runs from any folder.

The new environment sees the test interpreter's installed packages (torch, viser, ...) through a
.pth file, so nothing is downloaded; the project itself comes only from the wheel.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

# What a build must not copy from a working tree: environments, caches, earlier build output.
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", "out", "runs"
)

_WHERE = """
import json, sys
from pilotnet.model.checkpoint import SHIPPED_MODEL
from pilotnet.commands.serve import BUNDLED_RECORDINGS
from app.assets import STATIC
import pilotnet
json.dump({"pilotnet": pilotnet.__file__, "model": str(SHIPPED_MODEL),
           "recordings": str(BUNDLED_RECORDINGS), "static": str(STATIC)}, sys.stdout)
"""


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, **kw)
    assert done.returncode == 0, f"{cmd} failed:\n{done.stdout}\n{done.stderr}"
    return done


def _clean_env() -> dict[str, str]:
    """The environment without PYTHONPATH, so no source tree shadows the installed package."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(wheel path, the build's output) for a copy of the working tree."""
    root = tmp_path_factory.mktemp("wheel")
    src = root / "src"
    shutil.copytree(REPO, src, ignore=_NOT_SOURCE)
    done = _run(
        [sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "--no-build-isolation"]
        + ["--no-index", "-w", str(root / "dist"), str(src)],
        env=_clean_env(),
    )
    (wheel,) = (root / "dist").glob("pilotnet_explorer-*.whl")
    return wheel, done.stdout + done.stderr


def _outer_site_packages() -> list[str]:
    """This interpreter's package folders in path order (its own, and any a .pth file added), never
    a source tree."""
    found = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    found += [p for p in sys.path if Path(p).name in ("site-packages", "dist-packages")]
    return [p for i, p in enumerate(found) if p not in found[:i] and Path(p).is_dir()]


@pytest.fixture(scope="module")
def venv(built, tmp_path_factory):
    """A new virtual environment with the wheel installed and this interpreter's packages visible."""
    wheel, _ = built
    env_dir = tmp_path_factory.mktemp("venv") / "env"
    _run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)])
    python = env_dir / "bin" / "python"
    _run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps"]
        + ["--no-index", str(wheel)],
        env=_clean_env(),
    )
    site = Path(
        _run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]
        ).stdout.strip()
    )
    # Added after the install, so pip never saw (or touched) this interpreter's packages.
    (site / "zz-outer-packages.pth").write_text("\n".join(_outer_site_packages()) + "\n")
    return env_dir, site


def test_the_build_prints_no_deprecation_or_ignored_package_warning(built):
    """The license is an SPDX string (PEP 639) and every data folder is declared as a package."""
    _, log = built
    for bad in ("deprecat", "buildbackendwarning", "would be ignored"):
        assert bad not in log.lower(), f"the build says {bad!r}:\n{log}"


def test_the_wheel_holds_every_module_the_model_recordings_assets_and_py_typed(built):
    """Every .py under pilotnet/ and app/ in the tree reaches the wheel (the package list in
    pyproject.toml is written by hand), with the data the commands find at run time."""
    wheel, _ = built
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {
        p.relative_to(REPO).as_posix()
        for pkg in ("pilotnet", "app")
        for p in (REPO / pkg).rglob("*.py")
        if "__pycache__" not in p.parts
    }
    assert modules - names == set()
    data = {
        "pilotnet/py.typed",
        "app/py.typed",
        "pilotnet/weights/pilotnet.pt",
        "pilotnet/logs/schemas/pilotnet.Steering.json",
        "app/static/style.css",
        "app/static/help.md",
        "app/static/slider_keys.js",
        "app/static/demo_road.jpg",
    }
    data |= {
        "pilotnet/recordings/" + p.relative_to(REPO / "recordings").as_posix()
        for p in (REPO / "recordings").rglob("*")
        if p.is_file() and p.suffix in (".mcap", ".md", "") and "__pycache__" not in p.parts
    }
    assert data - names == set()
    assert any(n.endswith(".dist-info/licenses/static/LICENSE-udacity-road.txt") for n in names)


def test_installed_package_finds_its_model_recordings_and_assets_inside_site_packages(
    venv, tmp_path
):
    """From another folder, the shipped model, bundled recordings and GUI assets resolve inside the
    new environment's site-packages, not in the source tree."""
    env_dir, site = venv
    done = _run([str(env_dir / "bin" / "python"), "-c", _WHERE], cwd=tmp_path, env=_clean_env())
    where = {k: Path(v) for k, v in json.loads(done.stdout).items()}
    for name, path in where.items():
        assert path.is_relative_to(site), (name, path)
        assert path.exists(), (name, path)
    assert where["model"] == site / "pilotnet" / "weights" / "pilotnet.pt"
    assert (where["recordings"] / "udacity-vehicle-road" / "test_video.mcap").is_file()
    assert (where["static"] / "style.css").is_file()


def test_installed_pilotnet_info_reads_a_bundled_recording_from_another_folder(venv, tmp_path):
    env_dir, site = venv
    clip = site / "pilotnet" / "recordings" / "udacity-vehicle-road" / "test_video.mcap"
    done = _run(
        [str(env_dir / "bin" / "pilotnet"), "info", str(clip), "--json"],
        cwd=tmp_path,
        env=_clean_env(),
    )
    info = json.loads(done.stdout)
    assert info["frames"] == 38
    assert (info["width"], info["height"]) == (640, 360)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_installed_pilotnet_demo_serves_the_bundled_recordings_with_the_shipped_model(
    venv, tmp_path
):
    """`pilotnet demo` from another folder opens every bundled recording with the shipped model."""
    env_dir, _ = venv
    n_bundled = len(list((REPO / "recordings").rglob("*.mcap")))
    assert n_bundled > 0
    env = _clean_env() | {"PYTHONUNBUFFERED": "1"}
    cmd = [str(env_dir / "bin" / "pilotnet"), "demo", "--port", str(_free_port())]
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 180
        assert proc.stdout is not None
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("PilotNet explorer:"):
                break
    finally:
        proc.kill()  # a server has nothing to save; SIGINT may be ignored where tests run
        proc.wait()
    out = "".join(lines)
    assert f"({n_bundled} of {n_bundled} recordings, model: shipped model" in out, out
