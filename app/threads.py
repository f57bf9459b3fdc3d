"""Background work of a tab (secondary panels, shift curves, exports) yields the CPU to the monitor.

The frame a user scrubs to is what they wait for; the layers, the shift curves (a 63-image batch)
and exports can come later. On Linux every thread has its own nice value, so raising it for
those threads lets the scheduler run the monitor's worker, the web server and the browser first.
"""

from __future__ import annotations

import os
import threading

BACKGROUND_NICE = 10


def run_in_background_priority(nice: int = BACKGROUND_NICE) -> bool:
    """Lower the calling thread's scheduling priority; False where the OS has no per-thread nice."""
    try:
        current = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), max(current, nice))
    except (AttributeError, OSError):  # not Linux: every thread shares the process priority
        return False
    return True
