"""The Trust tab in a real browser: opening it starts the checks of the paused frame, and the page
shows the deletion and insertion curves, the randomisation strip and the fidelity score; leaving
it stops them. Headless Chromium as in test_browser.py (its fixtures and helpers are shared)."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest
from test_browser import (  # noqa: F401 (fixtures)
    ARTIFACTS,
    CHROMIUM,
    browser,
    explorer,
    open_tab,
    wait_for,
)

from app.trust import NO_SCORE

pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Chromium is missing: apt-get install -y chromium"
    ),
]

# The decoded size of every GUI image the page shows, as PNG bytes (blob URLs read back).
VISIBLE_IMAGES_JS = """async () => {
  const out = [];
  for (const img of document.querySelectorAll("img[src^='blob:']")) {
    const r = img.getBoundingClientRect();
    if (r.width < 2 || r.height < 2) continue;
    const blob = await (await fetch(img.src)).blob();
    const buf = new Uint8Array(await blob.arrayBuffer());
    let s = ""; for (const b of buf) s += String.fromCharCode(b);
    out.push(btoa(s));
  }
  return out;
}"""


def visible_images(page) -> list[np.ndarray]:
    imgs = []
    for b64 in page.evaluate(VISIBLE_IMAGES_JS):
        data = np.frombuffer(base64.b64decode(b64), np.uint8)
        img = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if img is not None:
            imgs.append(img[..., ::-1])
    return imgs


def test_opening_the_trust_tab_shows_the_curves_and_the_score(browser, explorer):  # noqa: F811
    page, session = open_tab(browser, explorer)
    trust_tab = page.get_by_role("tab", name="Trust")
    assert not session.snapshot().trust_open
    trust_tab.click()
    wait_for(lambda: session.snapshot().trust_open, what="the page to say the tab is open")
    wait_for(
        lambda: (
            "deletion area" in session.rendered.trust_text
            and (
                "Class 1 share" in session.rendered.trust_text
                or NO_SCORE in session.rendered.trust_text
            )
        ),
        timeout=120,
        what="the checks and the score on the server",
    )
    page.wait_for_function(
        "() => document.body.innerText.includes('deletion area')"
        " && document.body.innerText.includes('Class 1 share')",
        timeout=30000,
    )
    # The tab's image is the one drawn on the server (PNG: exactly its pixels).
    want = session.rendered.trust
    wait_for(
        lambda: any(
            i.shape == want.shape and np.array_equal(i, want) for i in visible_images(page)
        ),
        timeout=30,
        what="the Trust image in the page",
    )
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "trust_tab.png"))
    computed = session.trust.computed
    assert computed == 1
    page.get_by_role("tab", name="Monitor").click()
    wait_for(lambda: not session.snapshot().trust_open, what="the page to say the tab is closed")
    page.context.close()
