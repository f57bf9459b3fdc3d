"""The Drive mode in a real browser: Start in the Drive folder, and the monitor image changes
while the distance counter grows (Playwright, Debian's headless Chromium, a real server)."""

from __future__ import annotations

import re

import pytest
from app_helpers import sensitive_model, write_drive
from browser_helpers import CHROMIUM, CHROMIUM_ARGS
from browser_helpers import wait_for as browser_wait_for

ARGS = CHROMIUM_ARGS

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Chromium is missing: apt-get install -y chromium"
    ),
]


def wait_for(pred, timeout: float = 60.0, what: str = "condition"):
    return browser_wait_for(pred, timeout, what)


@pytest.fixture(scope="module")
def explorer(tmp_path_factory):
    from app.server import Explorer
    from app.threads import compute_threads

    folder = tmp_path_factory.mktemp("logs")
    write_drive(folder / "a_drive.mcap", n=4)
    with compute_threads(1):
        ex = Explorer([folder], sensitive_model(), host="127.0.0.1", port=0, record_dir=folder)
        yield ex
        ex.stop()


def distance_m(page) -> float | None:
    """The distance the Drive folder's counters show, in metres (None before a drive)."""
    m = re.search(r"distance (\d+) m", page.inner_text("body"))
    return float(m.group(1)) if m else None


def test_a_drive_started_in_the_browser_moves_the_monitor_and_the_distance(explorer):
    with playwright_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            before = set(explorer.sessions)
            page.goto(explorer.url)
            page.wait_for_function("() => !document.body.innerText.includes('Connecting...')")
            sid = wait_for(lambda: set(explorer.sessions) - before, what="a new session")
            session = explorer.sessions[next(iter(sid))]
            wait_for(lambda: session.rendered.renders > 0, what="the first render")
            session.drive.dw.random.value = False  # a known road: seed 10,000
            page.get_by_text("Drive", exact=True).first.click()  # the folder starts closed
            page.get_by_role("button", name="Start drive").click()
            wait_for(lambda: session.drive.runner.latest() is not None, what="the drive")
            img = page.locator("img[src^='blob:']").first
            sources = {img.get_attribute("src")}
            wait_for(
                lambda: sources.add(img.get_attribute("src")) or len(sources) >= 4,
                what="the monitor image to change three times",
            )
            first = wait_for(lambda: distance_m(page), what="the distance counter")
            wait_for(lambda: (distance_m(page) or 0) > first + 5, what="the distance to grow")
            assert session.rendered.key.recording < 0, "the monitor shows the live frame"
        finally:
            browser.close()
