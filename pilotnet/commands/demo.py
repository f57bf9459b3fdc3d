"""`pilotnet demo`: the explorer on the shipped model and the bundled recordings (what `make demo` runs)."""

from __future__ import annotations

import argparse

from pilotnet.commands.serve import BUNDLED_RECORDINGS, serve


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="start the explorer on the shipped model and the bundled recordings",
        description=(
            "Start the explorer exactly as `pilotnet serve` with its defaults: the shipped model "
            f"and the drive logs in {BUNDLED_RECORDINGS.name}/. Open the printed URL in a browser."
        ),
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    p.set_defaults(func=lambda a: serve(None, None, a.host, a.port))
