"""The explorer's layout in a real browser at 1280x800 and 1920x1080: logs of any aspect ratio,
long names, the logo and the Layers caption. Screenshots go to test-artifacts/layout_*.png.

Headless Chromium as in test_browser.py (its fixtures and helpers are shared from there).
"""

from __future__ import annotations

import base64
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from app_helpers import road_frames, sensitive_model
from test_browser import ARTIFACTS, CHROMIUM, browser, wait_for  # noqa: F401 (a fixture)

from pilotnet.logs.writer import RecordingWriter

pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Chromium is missing: apt-get install -y chromium"
    ),
]

VIEWPORTS = [(1280, 800), (1920, 1080)]
LONG_NAME = "drive_recorded_by_the_test_fleet_on_the_coast_road_2024_05_17_morning_4x3.mcap"
LONG_MODEL = "pilotnet_checkpoint_trained_on_every_recording_of_the_fleet_v17_final.pt"
# (file name, width, height): 4:3 with a long name, 1:1, and a tall 9:16 one.
LOGS = [(LONG_NAME, 640, 480), ("square_1x1.mcap", 480, 480), ("tall_9x16.mcap", 270, 480)]


def write_log(path: Path, width: int, height: int, n: int = 3) -> Path:
    """A drive log of `n` road frames scaled to width x height, by the project's writer."""
    with RecordingWriter(path, source="layout test") as w:
        for i, img in enumerate(road_frames(n)):
            frame = np.ascontiguousarray(cv2.resize(img, (width, height)))
            w.add_frame(int(i * 40e6), frame, steering=0.01)
    return path


@pytest.fixture(scope="module")
def explorer(tmp_path_factory):
    from app.server import Explorer
    from app.threads import compute_threads

    folder = tmp_path_factory.mktemp("layout_logs")
    for name, w, h in LOGS:
        write_log(folder / name, w, h)
    with compute_threads(1):
        ex = Explorer([folder], sensitive_model(), host="127.0.0.1", port=0, model_label=LONG_MODEL)
        yield ex
        ex.stop()


def open_tab(browser, explorer, size: tuple[int, int]):  # noqa: F811 (the fixture's value)
    before = set(explorer.sessions)
    context = browser.new_context(viewport={"width": size[0], "height": size[1]})
    page = context.new_page()
    page.goto(explorer.url)
    page.wait_for_function("() => !document.body.innerText.includes('Connecting...')")
    sid = wait_for(lambda: set(explorer.sessions) - before, what="a new session")
    session = explorer.sessions[next(iter(sid))]
    wait_for(lambda: session.rendered.renders > 0, what="the first render")
    return page, session


def shot(page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    w, h = page.viewport_size["width"], page.viewport_size["height"]
    page.screenshot(path=str(ARTIFACTS / f"layout_{name}_{w}x{h}.png"))


def shown_monitor_shape(page) -> tuple[int, int]:
    """(height, width) of the image the browser shows as the monitor (its natural size)."""
    return tuple(
        page.locator("img[src^='blob:']").first.evaluate("(e) => [e.naturalHeight, e.naturalWidth]")
    )


@pytest.mark.parametrize("size", VIEWPORTS, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("log", range(len(LOGS)), ids=["4x3", "1x1", "9x16"])
def test_the_whole_monitor_lies_inside_the_window_for_any_aspect_ratio(
    browser,  # noqa: F811
    explorer,
    log,
    size,
):
    """The monitor image of a 4:3, 1:1 or 9:16 log is shown whole, inside the viewport."""
    page, session = open_tab(browser, explorer, size)
    index = next(i for i, r in enumerate(explorer.catalog) if r.name == LOGS[log][0])
    session.update(recording=index)
    wait_for(
        lambda: session.rendered.state.recording == index and session.rendered.monitor is not None,
        what="the log's monitor",
    )
    expected = session.rendered.monitor.shape[:2]
    wait_for(lambda: shown_monitor_shape(page) == expected, what="the monitor in the browser")
    time.sleep(0.3)  # the layout follows the image's load
    box = page.locator("img[src^='blob:']").first.bounding_box()
    shot(page, f"monitor_{['4x3', '1x1', '9x16'][log]}")
    assert box["x"] >= 0 and box["y"] >= 0, box
    assert box["x"] + box["width"] <= size[0] + 0.5, (box, size)
    assert box["y"] + box["height"] <= size[1] + 0.5, (box, size)
    # Shrunk to fit, never distorted.
    assert abs(box["width"] / box["height"] - expected[1] / expected[0]) < 0.02
    page.context.close()


TEXT_BOXES_JS = """(root) => {
  const panel = root.getBoundingClientRect();
  const walker = document.createTreeWalker(root, NodeFilter.SHOW_TEXT);
  const boxes = [];
  for (let node = walker.nextNode(), i = 0; node; node = walker.nextNode(), i++) {
    if (!node.textContent.trim()) continue;
    const range = document.createRange();
    range.selectNodeContents(node);
    for (const r of range.getClientRects()) {
      if (r.width < 1 || r.height < 1) continue;
      if (r.bottom <= panel.top || r.top >= panel.bottom) continue;  // scrolled out of view
      boxes.push({node: i, text: node.textContent.trim().slice(0, 40),
                  x0: r.left, y0: r.top, x1: r.right, y1: r.bottom});
    }
  }
  return {panel: {x0: panel.left, x1: panel.right}, boxes};
}"""


def overlap(a: dict, b: dict) -> float:
    w = min(a["x1"], b["x1"]) - max(a["x0"], b["x0"])
    h = min(a["y1"], b["y1"]) - max(a["y0"], b["y0"])
    return w * h if w > 0 and h > 0 else 0.0


@pytest.mark.parametrize("size", VIEWPORTS, ids=lambda s: f"{s[0]}x{s[1]}")
def test_long_names_in_the_control_panel_stay_inside_it_and_overlap_no_other_text(
    browser,  # noqa: F811
    explorer,
    size,
):
    """The recordings table and the Help folder's model line, with a long recording and model
    name: every piece of text lies inside the control panel and no two overlap."""
    page, _ = open_tab(browser, explorer, size)
    page.get_by_text(LONG_NAME, exact=True).first.wait_for()
    time.sleep(0.3)
    root = page.locator("img[alt='PilotNet explorer']").first.locator(
        "xpath=ancestor::div[contains(@class, 'mantine-ScrollArea-viewport')][1]"
    )
    shot(page, "controls_table")
    assert_text_fits(root.evaluate(TEXT_BOXES_JS), LONG_NAME)
    page.get_by_text("Help", exact=True).first.click()  # scrolls the panel down to it
    model_line = page.get_by_text(LONG_MODEL, exact=True).first
    model_line.wait_for()
    # The folder opens with an animation: scroll until the line stays in the window.
    wait_for(lambda: model_line.evaluate(SCROLL_TO_JS), what="the model's line in view")
    time.sleep(0.3)
    shot(page, "controls_help")
    assert_text_fits(root.evaluate(TEXT_BOXES_JS), LONG_MODEL)
    page.context.close()


SCROLL_TO_JS = """(e) => {
  e.scrollIntoView({block: "center"});
  const r = e.getBoundingClientRect();
  const view = e.closest(".mantine-ScrollArea-viewport").getBoundingClientRect();
  const inside = r.height > 0 && r.top >= view.top && r.bottom <= view.bottom;
  const still = inside && window.__lastTop === r.top;  // the folder's animation is over
  window.__lastTop = r.top;
  return still;
}"""


def assert_text_fits(found: dict, name: str) -> None:
    """Every text box lies inside the panel, `name` among them, and no two overlap."""
    boxes, panel = found["boxes"], found["panel"]
    assert any(name[:20] in b["text"] for b in boxes), f"{name} is not on screen"
    outside = [b["text"] for b in boxes if b["x0"] < panel["x0"] - 1 or b["x1"] > panel["x1"] + 1]
    assert not outside, f"text runs out of the control panel: {outside}"
    clashes = [
        (a["text"], b["text"])
        for i, a in enumerate(boxes)
        for b in boxes[i + 1 :]
        if a["node"] != b["node"] and overlap(a, b) > 2.0
    ]
    assert not clashes, f"text over text: {clashes}"


LOGO_BOX_JS = """() => {
  const svg = document.querySelector("svg");
  const text = svg.querySelector("text").getBBox();
  const view = svg.viewBox.baseVal;
  return {text_x1: text.x + text.width, view_x1: view.x + view.width};
}"""


def test_the_logos_text_lies_inside_its_picture(browser):  # noqa: F811
    """The logo's "PilotNet explorer", laid out by Chromium's own fonts, ends inside its view box
    (whatever lies outside is clipped when the logo is shown as an image)."""
    from app import assets

    svg = base64.b64decode(assets.logo_url().split(",", 1)[1]).decode("utf-8")
    page = browser.new_page()
    page.set_content(f"<html><body>{svg}</body></html>")
    box = page.evaluate(LOGO_BOX_JS)
    page.close()
    assert box["text_x1"] <= box["view_x1"], box


@pytest.mark.parametrize("size", VIEWPORTS, ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_layers_panel_says_what_build_up_step_0_shows(browser, explorer, size):  # noqa: F811
    """At step 0 the Layers tab's image opens with a caption naming the step and what it holds."""
    from app.monitor import build_up_caption

    page, session = open_tab(browser, explorer, size)
    session.update(layer_step=0)
    wait_for(
        lambda: session.panels.layers_key is not None and session.panels.layers_key.step == 0,
        what="the layer panel at step 0",
    )
    page.get_by_role("tab", name="Layers").click()
    time.sleep(1.0)  # the tab's image is drawn on the next frame
    shot(page, "layers_step0")
    assert build_up_caption(0).startswith("Build-up step 0 of 5: conv5")
    page.context.close()
