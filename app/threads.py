"""How the explorer's threads share the CPU: one thread per compute call, and background priority.

Each tab has its own render, prefetch, panel and curve workers, and a PilotNet forward pass or an
OpenCV resize is small: split over the cores, each call only contends with the other workers.
`compute_threads` sets torch and OpenCV to one thread each for the whole process (`pilotnet
serve` holds it for the server's life).

The frame a user scrubs to is what they wait for; the layers, the shift curves (a 63-image batch)
and exports can come later. On Linux every thread has its own nice value, so raising it for
those threads lets the scheduler run the monitor's worker, the web server and the browser first.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator

import cv2
import torch

BACKGROUND_NICE = 10


@contextlib.contextmanager
def compute_threads(n: int = 1) -> Iterator[None]:
    """torch's intra-op threads and OpenCV's threads set to `n` inside the block, restored after."""
    saved = torch.get_num_threads(), cv2.getNumThreads()
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        torch.set_num_threads(saved[0])
        cv2.setNumThreads(saved[1])


def run_in_background_priority(nice: int = BACKGROUND_NICE) -> bool:
    """Lower the calling thread's scheduling priority; False where the OS has no per-thread nice."""
    try:
        current = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), max(current, nice))
    except (AttributeError, OSError):  # not Linux: every thread shares the process priority
        return False
    return True
