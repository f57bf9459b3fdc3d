"""`pilotnet serve`: the browser explorer (viser) over a model and a folder of drive logs."""

from __future__ import annotations

import argparse
import socket
import time
from pathlib import Path
from typing import TYPE_CHECKING

from pilotnet.commands.model_flags import add_model_flags, import_options
from pilotnet.errors import PilotNetError
from pilotnet.options import UNTRAINED
from pilotnet.resources import package_path

if TYPE_CHECKING:
    from pilotnet.model.formats import ImportOptions

__all__ = ["BUNDLED_RECORDINGS", "serve"]

BUNDLED_RECORDINGS = package_path("pilotnet.recordings")  # recordings/ in the repository


class ServeError(PilotNetError):
    """The server cannot listen where it was asked to."""


def check_address(host: str, port: int) -> None:
    """Raise ServeError unless `port` is a port and `host` an address of this machine: viser
    itself would retry a bad one a thousand times and then wait for ever."""
    if not 0 <= port <= 65535:
        raise ServeError(f"--port {port}: not a port number (0 to 65535)")
    try:
        infos = socket.getaddrinfo(
            host or None, 0, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )
    except (socket.gaierror, UnicodeError) as e:
        raise ServeError(
            f"--host {host!r}: no such address ({getattr(e, 'strerror', e)})"
        ) from None
    reason = "no address"
    for family, kind, proto, _name, addr in infos:
        try:
            with socket.socket(family, kind, proto) as s:
                s.bind((addr[0], 0))  # any free port: only the address is in question here
            return
        except OSError as e:
            reason = e.strerror or str(e)
    raise ServeError(f"--host {host!r}: cannot listen there ({reason})")


def _megabytes(text: str) -> int:
    try:
        mb = int(text)
    except ValueError:
        mb = -1
    if mb < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of megabytes >= 0")
    return mb


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serve",
        help="open the explorer in the browser: the PilotNet monitor over drive logs",
        description=(
            "Serve the PilotNet explorer: every browser tab gets its own monitor (camera with ROI, "
            "steering, salient objects, layers, shift test, 3D view, export). Reads only the "
            "files and folders given."
        ),
    )
    p.add_argument(
        "paths",
        nargs="*",
        metavar="PATH",
        help=f"MCAP recordings or folders of them (default: the bundled {BUNDLED_RECORDINGS.name}/)",
    )
    p.add_argument(
        "--model",
        default=None,
        metavar="FILE",
        help=(
            "model to explain: a checkpoint, Keras .h5, state_dict, TorchScript or torch.export "
            "file (default: the shipped model); "
            f"'{UNTRAINED}' uses PilotNet with seeded random weights, to try the GUI before a "
            "model is trained (its saliency and steering mean nothing)"
        ),
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument(
        "--port", type=int, default=8080, help="port (default 8080; the next free one if busy)"
    )
    p.add_argument(
        "--cache-mb",
        type=_megabytes,
        default=512,
        metavar="MB",
        help=(
            "memory for the frames last analysed, shared by all tabs: going back to one of them "
            "shows it at once (default 512, the last 80 frames of 960x540; 0 keeps none)"
        ),
    )
    p.add_argument(
        "--compare",
        default=None,
        metavar="FILE",
        help="a second model to show beside the first (a Compare tab, its output on the "
        "timeline); the flags below are for --model, this one takes the card beside it",
    )
    p.add_argument(
        "--analysis",
        action="append",
        type=Path,
        default=None,
        metavar="DIR",
        help="a folder of `pilotnet analyse` tables for the timeline (repeatable; a table "
        "beside its log is found without it; otherwise the timeline is computed)",
    )
    add_model_flags(p)
    p.set_defaults(func=run)


def serve(
    paths: list[str | Path] | None = None,
    model: str | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    cache_mb: int = 512,
    options: ImportOptions | None = None,
    analysis: list[Path] | None = None,
    compare: str | None = None,
) -> int:
    """Run the explorer until interrupted; the lead's `pilotnet demo` calls this too."""
    check_address(host, port)  # before the model loads: at once
    from pilotnet.model.checkpoint import resolve_model  # torch: only once the command runs

    m, label, notes = resolve_model(model, options)
    for note in notes:
        print(f"assumed: {note}")
    cm, clabel = None, ""
    if compare is not None:
        cm, clabel, cnotes = resolve_model(compare)
        for note in cnotes:
            print(f"assumed for --compare: {note}")
    # viser is imported by the app only, never by pilotnet/
    from app.server import Explorer
    from app.threads import compute_threads

    with compute_threads(1):
        explorer = Explorer(
            list(paths) if paths else [BUNDLED_RECORDINGS],
            m,
            host,
            port,
            model_label=label,
            cache_mb=cache_mb,
            analysis=list(analysis or []),
            compare=cm,
            compare_label=clabel,
        )
        n_ok = sum(1 for i in explorer.catalog if not i.error)
        print(
            f"PilotNet explorer: {explorer.url}  ({n_ok} of {len(explorer.catalog)} recordings, model: {label})"
        )
        for i in explorer.catalog:
            if i.error:
                print(f"  unreadable: {i.error}")
        if explorer.reachable_from_network:
            print(_network_warning(host))
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
        finally:
            explorer.stop()
    return 0


def _network_warning(host: str) -> str:
    where = "all of this machine's addresses" if host in ("", "0.0.0.0", "::") else host
    hint = (
        " (from another machine, put this machine's address in place of 127.0.0.1, twice)"
        if host in ("", "0.0.0.0", "::")
        else ""
    )
    return (
        f"warning: listening on {where}, reachable from the network: only a browser given the "
        f"token in the URL above gets in{hint}"
    )


def run(args: argparse.Namespace) -> int:
    return serve(
        args.paths,
        args.model,
        args.host,
        args.port,
        args.cache_mb,
        import_options(args),
        args.analysis,
        args.compare,
    )
