"""Road-world rendering speed at 640x360 on one core, per scenario, against the 50 frames/s target.

Drives each scenario with the simulated driver and times `Renderer.render` per frame (OpenCV
limited to one thread), with and without the label image, plus the closed-loop step without
rendering. Prints a Markdown table: median milliseconds per frame (CPU time of this process, which
a shared machine disturbs less than wall time; wall time beside it), frames per second, and the
ratio to the 20 ms budget of 50 frames/s (below 1 meets it).

    python benchmarks/bench_sim.py [--frames 60] [--scenarios NAME ...]
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2

from pilotnet.sim.camera import Camera
from pilotnet.sim.driver import Driver
from pilotnet.sim.render import Renderer
from pilotnet.sim.scenarios import SCENARIOS, make_world
from pilotnet.sim.simulation import Simulation

BUDGET_MS = 1000.0 / 50


def time_drive(
    name: str, frames: int, labels: bool, seed: int = 11
) -> tuple[list[float], list[float], float]:
    """(CPU ms per frame, wall ms per frame, renderer set-up seconds) over a driven stretch."""
    world = make_world(name, seed, 2000.0)
    t0 = time.process_time()
    renderer = Renderer(world, Camera())
    setup = time.process_time() - t0
    sim = Simulation(world, render=False, renderer=renderer)
    driver = Driver(world, sim.dt, seed=seed)
    cpu, wall = [], []
    for _ in range(frames):
        sim.step(driver.steer(sim.pose, sim.s, sim.speed))
        c0, w0 = time.process_time(), time.perf_counter()
        renderer.render(sim.pose, sim.s, sim.t, labels=labels)
        cpu.append((time.process_time() - c0) * 1000)
        wall.append((time.perf_counter() - w0) * 1000)
    return cpu, wall, setup


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    args = ap.parse_args()
    cv2.setNumThreads(1)  # one core, as the target says
    print(
        f"| scenario | labels | CPU ms/frame | wall ms/frame | frames/s (CPU) | ratio to {BUDGET_MS:.0f} ms | set-up s |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    for name in args.scenarios:
        for labels in (True, False):
            cpu, wall, setup = time_drive(name, args.frames, labels)
            c, w = statistics.median(cpu), statistics.median(wall)
            print(
                f"| {name} | {'yes' if labels else 'no'} | {c:.1f} | {w:.1f} | {1000 / c:.0f} | {c / BUDGET_MS:.2f} | {setup:.2f} |"
            )
    # The closed loop without a camera: kinematics and road-frame projection only.
    world = make_world("mixed-random", 11, 3000.0)
    sim = Simulation(world, render=False)
    driver = Driver(world, sim.dt, seed=11)
    c0 = time.process_time()
    n = 0
    while not sim.done and n < 2000:
        sim.step(driver.steer(sim.pose, sim.s, sim.speed))
        n += 1
    per = (time.process_time() - c0) * 1000 / n
    print(f"\nclosed-loop step without rendering (driver + 4 kinematic substeps): {per:.3f} ms CPU")


if __name__ == "__main__":
    main()
