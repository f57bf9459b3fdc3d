"""What every real-browser test and benchmark shares: Debian's Chromium, its flags, and polling.

Playwright's own browser download does not work here, so Chromium is launched from its Debian
path with the flags of ../shared/docs/browser-testing.md (no --disable-webgl: viser's client needs
WebGL, which Chromium renders in software).
"""

from __future__ import annotations

import time
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
# Benchmarks time several tabs at once: none of them may be throttled as a background tab.
UNTHROTTLED_ARGS = [
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
    *CHROMIUM_ARGS,
]


def wait_for(pred, timeout: float = 30.0, what: str = "condition", every: float = 0.05):
    """Poll `pred` every `every` seconds until it returns something truthy; fail with `what`
    after `timeout` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
