"""`pilotnet sim`: record drives in the road world, list its scenarios, render one frame."""

from __future__ import annotations

import argparse
from pathlib import Path

from pilotnet.atomic import write_atomically
from pilotnet.commands.args import (
    check_output_file,
    int_range,
    nonnegative_float,
    positive_float,
    seed,
    signed_float,
)
from pilotnet.errors import PilotNetError

# pilotnet.sim.record's MAX_SECONDS and MAX_FPS (a test checks they agree); written here too so
# that `pilotnet --help` does not import the renderer.
MAX_SECONDS = 3600.0
MAX_FPS = 120.0
MAX_S_M = 20_000.0  # metres along the road that `sim frame` builds a world for


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim", help="the road world: record synthetic drives with ground truth"
    )
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    rec = sub.add_parser("record", help="drive a scenario and write an MCAP recording")
    rec.add_argument("--scenario", required=True, help="a name from `pilotnet sim list`")
    rec.add_argument(
        "--seconds",
        type=positive_float(MAX_SECONDS, "s"),
        default=20.0,
        help=f"length of the drive, at most {MAX_SECONDS:g} (default 20)",
    )
    rec.add_argument("--seed", type=seed, default=0, help="world and driver seed (default 0)")
    rec.add_argument(
        "--fps",
        type=positive_float(MAX_FPS),
        default=20.0,
        help=f"camera frames per second, at most {MAX_FPS:g} (default 20)",
    )
    rec.add_argument(
        "--jpeg-quality",
        type=int_range(1, 100),
        default=90,
        help="camera JPEG quality (default 90)",
    )
    rec.add_argument("--out", required=True, type=Path, help="output .mcap file")
    rec.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    rec.set_defaults(func=_record)
    ls = sub.add_parser("list", help="the scenarios and what each shows")
    ls.set_defaults(func=_list)
    fr = sub.add_parser("frame", help="render one frame (and its labels) of a scenario to PNG")
    fr.add_argument("--scenario", required=True)
    fr.add_argument("--seed", type=seed, default=0)
    fr.add_argument(
        "--s",
        type=nonnegative_float(MAX_S_M, "m"),
        default=80.0,
        help=f"metres along the road, at most {MAX_S_M:g} (default 80)",
    )
    fr.add_argument(
        "--offset", type=signed_float(20.0, "m"), default=0.0, help="metres left of the lane centre"
    )
    fr.add_argument(
        "--yaw",
        type=signed_float(1.5, "rad"),
        default=0.0,
        help="radians left of the road direction",
    )
    fr.add_argument("--out", required=True, type=Path, help="PNG; labels go to NAME.labels.png")
    fr.add_argument("--overwrite", action="store_true")
    fr.set_defaults(func=_frame)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _record(args: argparse.Namespace) -> int:
    from pilotnet.sim.record import record

    check_output_file(args.out, args.overwrite)
    path = record(
        args.scenario,
        args.seconds,
        args.seed,
        args.out,
        fps=args.fps,
        overwrite=args.overwrite,
        jpeg_quality=args.jpeg_quality,
        progress=True,
    )
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


def _list(args: argparse.Namespace) -> int:
    from pilotnet.sim.scenarios import SCENARIOS

    width = max(len(n) for n in SCENARIOS)
    for name, sc in SCENARIOS.items():
        print(f"{name:<{width}}  {sc.description}")
    return 0


def _frame(args: argparse.Namespace) -> int:
    import cv2

    from pilotnet.sim.labels import colorize
    from pilotnet.sim.render import Renderer
    from pilotnet.sim.scenarios import make_world

    out: Path = args.out
    lab_out = out.with_suffix(".labels.png")
    for p in (out, lab_out):
        check_output_file(p, args.overwrite)
    world = make_world(args.scenario, args.seed, args.s + 400.0)
    res = Renderer(world).render(world.pose(args.s, args.offset, args.yaw), args.s, 0.0)
    assert res.labels is not None  # render() makes labels by default
    for path, img in ((out, res.image), (lab_out, colorize(res.labels))):

        def write_png(tmp: Path, path: Path = path, img=img) -> None:
            if not cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise PilotNetError(f"{path}: could not write the PNG")

        write_atomically(path, write_png, suffix=".png")
        print(f"wrote {path}")
    return 0
