"""The explorer in a real browser: Playwright drives Debian's headless Chromium against a real server.

One server and one browser for the whole module (a few seconds to start); each test opens its own
page, which is its own browser tab and so its own session on the server. Server-side values are
polled until they match (the browser throttles slider messages), never waited for a fixed time.
"""

from __future__ import annotations

import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from app_helpers import sensitive_model, write_drive
from browser_helpers import CHROMIUM, CHROMIUM_ARGS, wait_for

from app.scene import CAMERA_POSITION

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
ARGS = [
    *CHROMIUM_ARGS,
    # A foreign site for the Origin test, served on this machine (a public address would be
    # Chromium's to block before the server could refuse it).
    "--host-resolver-rules=MAP evil.example.com 127.0.0.1",
]

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        not CHROMIUM.exists(), reason="Chromium is missing: apt-get install -y chromium"
    ),
]


@pytest.fixture(scope="module")
def explorer(tmp_path_factory):
    from app.server import Explorer
    from app.threads import compute_threads

    folder = tmp_path_factory.mktemp("logs")
    write_drive(folder / "a_drive.mcap", n=12)
    (folder / "b_broken.mcap").write_bytes(b"this is not an MCAP file")
    write_drive(folder / "c_corrupt_frame.mcap", n=3, corrupt={0})
    with compute_threads(1):  # as `pilotnet serve` runs it
        ex = Explorer([folder], sensitive_model(), host="127.0.0.1", port=0)
        yield ex
        ex.stop()


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def open_tab(browser, explorer):
    """A new browser context (a tab of its own) on the explorer, and the server's session for it."""
    before = set(explorer.sessions)
    context = browser.new_context(viewport={"width": 1600, "height": 1000}, accept_downloads=True)
    page = context.new_page()
    t0 = time.monotonic()
    page.goto(explorer.url)
    page.wait_for_function("() => !document.body.innerText.includes('Connecting...')")
    t1 = time.monotonic()
    sid = wait_for(lambda: set(explorer.sessions) - before, what="a new session")
    session = explorer.sessions[next(iter(sid))]
    wait_for(lambda: session.rendered.renders > 0, what="the first render")
    print(f"tab open {t1 - t0:.2f} s, first render {time.monotonic() - t1:.2f} s")
    return page, session


def gui_images(page):
    return page.locator("img[src^='blob:']")


def monitor_src(page) -> str:
    return gui_images(page).first.get_attribute("src")


def widget_id(page, label: str) -> str:
    """The element id of the widget whose <label> says `label`."""
    return page.locator("label", has_text=label).first.get_attribute("for")


def slider_handle(page, label: str):
    return page.locator(f'[id="{widget_id(page, label)}"] [role=slider]')


def move_slider(page, label: str, key: str, times: int) -> None:
    """Focus the slider whose <label> says `label` and press an arrow key."""
    handle = slider_handle(page, label)
    handle.focus()
    for _ in range(times):
        handle.press(key)


def test_monitor_shows_the_camera_frame_with_a_green_roi_rectangle(browser, explorer):
    """The first GUI image is the monitor: a pure-green rectangle where the ROI lies, after JPEG.

    The screenshot of the whole page is kept as a test artifact (test-artifacts/monitor.png).
    """
    page, session = open_tab(browser, explorer)
    wait_for(lambda: gui_images(page).count() > 0, what="GUI images")
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "monitor.png"))
    shot = gui_images(page).first.screenshot()
    img = cv2.cvtColor(
        cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB
    )
    h, w = img.shape[:2]
    r, g, b = (img[..., i].astype(int) for i in range(3))
    green = (g > 200) & (r < 80) & (b < 80)
    # Hand-computed: default ROI (0, 0.45, 1, 0.5) of the 960x540 frame drawn at the top of the
    # 960-px-wide monitor: its top edge at row 243 of the monitor image, bottom edge at row 512.
    scale = w / 960
    top, bottom = int(243 * scale), int(512 * scale)
    band = lambda row: green[max(0, row - 3) : row + 4].any(axis=0).mean()  # noqa: E731
    assert band(top) > 0.9 and band(bottom) > 0.9, "ROI's top and bottom edges are green across"
    assert band(int(100 * scale)) < 0.05, "no green line in the sky above the ROI"
    left_col = green[top:bottom, : max(2, int(4 * scale))].any(axis=1).mean()
    assert left_col > 0.9, "ROI's left edge is green"
    page.context.close()


def test_moving_frame_changes_the_image(browser, explorer):
    """ArrowRight on the "Frame" slider moves this tab to frame 2 and a new monitor image arrives."""
    page, session = open_tab(browser, explorer)
    before = monitor_src(page)
    first = session.rendered.monitor.copy()
    move_slider(page, "Frame", "ArrowRight", 2)
    wait_for(lambda: session.snapshot().frame == 2, what="frame 2 on the server")
    wait_for(lambda: session.rendered.state.frame == 2, what="frame 2 rendered")
    wait_for(lambda: monitor_src(page) != before, what="a new image in the browser")
    assert np.abs(session.rendered.monitor.astype(int) - first).mean() > 1.0
    page.context.close()


def test_the_time_text_catches_up_after_quick_steps(browser, explorer, monkeypatch):
    """Steps faster than the text's rate still end with the text naming the frame shown."""
    import app.render

    monkeypatch.setattr(app.render, "TEXT_HZ", 0.2)  # every step within 5 s is held back
    page, session = open_tab(browser, explorer)
    # Five key presses 30 ms apart, in the page: quicker than Playwright's own round trips.
    page.evaluate(
        """async (id) => {
          const thumb = document.querySelector(`[id="${id}"] [role=slider]`);
          for (let i = 0; i < 5; i++) {
            for (const type of ['keydown', 'keyup'])
              thumb.dispatchEvent(new KeyboardEvent(type, {key: 'ArrowRight', code: 'ArrowRight', bubbles: true}));
            await new Promise((r) => setTimeout(r, 30));
          }
        }""",
        widget_id(page, "Frame"),
    )
    wait_for(lambda: session.rendered.state.frame == 5, what="frame 5 rendered")
    wait_for(lambda: "frame 5 (0-11)" in session.widgets.time.content, what="the text for frame 5")
    page.get_by_text("frame 5 (0-11)").wait_for()
    page.context.close()


def test_arrow_keys_on_the_frame_slider_step_frames_and_leave_the_3d_view_alone(browser, explorer):
    """Holding ArrowRight on "Frame" steps the frame; the 3D camera stays where it was.

    viser reads arrow keys on the page as camera moves; the control press on the page itself shows
    that it still does, so the camera would have turned had the slider's keys reached it.
    """
    page, session = open_tab(browser, explorer)
    camera = session.client.camera

    def settled():
        # The tab's first pose comes from the server (RoadScene) and may reach the browser after
        # the first render, with the browser's own default pose reported in between: wait for
        # the starting pose, then for a second without any camera report (the browser reports
        # its camera whenever it moves).
        if camera.update_timestamp == 0 or not np.allclose(
            camera.position, CAMERA_POSITION, atol=0.05
        ):
            return False
        stamp = camera.update_timestamp
        time.sleep(1.0)
        return camera.update_timestamp == stamp

    wait_for(settled, what="the camera to keep still at the scene's starting pose")
    wxyz = camera.wxyz.copy()
    handle = slider_handle(page, "Frame")
    handle.focus()
    handle.press("ArrowRight", delay=400)  # held for 0.4 s: 20 degrees of turn if it leaked
    wait_for(lambda: session.rendered.state.frame == 1, what="frame 1 rendered")
    time.sleep(0.5)  # the camera is sent every 20 ms; give a leaked turn time to arrive
    assert np.abs(camera.wxyz - wxyz).max() < 1e-6, "the slider's arrow key turned the 3D view"
    page.evaluate("() => document.activeElement.blur()")  # the key now goes to the page
    page.keyboard.press("ArrowRight", delay=400)
    wait_for(lambda: np.abs(camera.wxyz - wxyz).max() > 1e-3, what="the control press to turn it")
    assert session.snapshot().frame == 1, "the key on the 3D view does not step frames"
    page.context.close()


def test_class1_shift_changes_the_test_image_and_the_steering_readout(browser, explorer):
    """Moving "Class 1 shift" re-renders the shifted test image and changes its steering output."""
    page, session = open_tab(browser, explorer)
    page.get_by_role("tab", name="Shift test").click()
    wait_for(lambda: session.rendered.shift is not None, what="the shift panel")
    steering0, panel0 = session.rendered.shift_steering, session.rendered.shift.copy()
    shift_img = page.locator("img[src^='blob:']:visible").first  # the Shift test tab's image
    src0 = shift_img.get_attribute("src")
    move_slider(page, "Class 1 shift", "ArrowRight", 12)
    wait_for(lambda: session.snapshot().class1_shift == 12, what="class 1 shift 12 on the server")
    wait_for(lambda: session.rendered.shift_steering != steering0, what="a new steering readout")
    wait_for(lambda: shift_img.get_attribute("src") != src0, what="a new test image")
    # The test image occupies rows 24..(24 + 317) of the panel: it changed.
    diff = np.abs(session.rendered.shift[24:340].astype(int) - panel0[24:340]).mean()
    assert diff > 0.5
    assert f"{session.rendered.shift_steering:+.4f}" != f"{steering0:+.4f}", "readout digits change"
    page.context.close()


def test_play_advances_the_frames_and_pause_stops_them(browser, explorer):
    """Ticking "Play" walks through the log at the frame rate; unticking it holds the frame."""
    page, session = open_tab(browser, explorer)
    page.get_by_label("Play").check()
    wait_for(lambda: session.rendered.state.frame >= 3, what="playback to reach frame 3")
    page.get_by_label("Play").uncheck()
    wait_for(lambda: not session.snapshot().playing, what="pause on the server")
    time.sleep(0.5)  # a frame already under way may still land
    held = session.rendered.state.frame
    time.sleep(0.5)  # at 10 frames/s, five more frames would have come
    assert session.rendered.state.frame == held
    page.context.close()


def test_the_layer_panel_is_drawn_for_paused_frames_only(browser, explorer, monkeypatch):
    """A step followed soon by "Play" draws no panels for the stepped frame; pausing does."""
    import app.panels

    # The step's panels wait for 3 s of quiet (0.6 s by default): time for Play to arrive.
    monkeypatch.setattr(app.panels, "SETTLE_S", 3.0)
    page, session = open_tab(browser, explorer)
    wait_for(lambda: session.panels.layers_key is not None, what="the first frame's layer panel")
    first = session.panels.layers_key
    move_slider(page, "Frame", "ArrowRight", 1)
    page.get_by_label("Play").check()
    wait_for(lambda: session.snapshot().playing, what="playback on the server")
    wait_for(lambda: session.rendered.state.frame >= 4, what="playback to reach frame 4")
    time.sleep(3.5)  # with the panels' settle time over, a stale panel would have come
    assert session.panels.layers_key == first, "panels were drawn while playing"
    page.get_by_label("Play").uncheck()
    wait_for(lambda: session.panels.layers_key != first, what="the paused frame's layer panel")
    assert session.panels.layers_key.frame.frame == session.rendered.state.frame
    page.context.close()


def test_the_3d_view_follows_a_frame_only_after_a_longer_quiet_than_the_panels(
    browser, explorer, monkeypatch
):
    """Stepping a frame every second redraws the layer panel for each frame but leaves the 3D
    view on the first; once the steps stop, the 3D view follows the last frame."""
    import app.panels

    monkeypatch.setattr(app.panels, "SETTLE_S", 0.3)
    monkeypatch.setattr(app.panels, "SCENE_SETTLE_S", 2.5)
    page, session = open_tab(browser, explorer)
    wait_for(lambda: session.panels.scene_key is not None, what="the first frame's 3D view")
    first = session.panels.scene_key
    handle = slider_handle(page, "Frame")
    handle.focus()
    for step in (1, 2, 3):
        handle.press("ArrowRight")
        wait_for(
            lambda s=step: session.panels.layers_key.frame.frame == s, what=f"frame {step}'s layers"
        )
        time.sleep(max(0.0, 1.0 - (time.monotonic() - session.tab.changed_at)))
        assert session.panels.scene_key == first, "the 3D view followed a frame passed in a second"
    wait_for(lambda: session.panels.scene_key.frame == 3, timeout=10, what="the 3D view at frame 3")
    page.context.close()


def test_export_figure_downloads_a_png_that_decodes(browser, explorer):
    """ "Export figure" sends the monitor as a PNG named after recording, frame and method."""
    page, session = open_tab(browser, explorer)
    t0 = time.monotonic()
    with page.expect_download() as dl:
        page.get_by_role("button", name="Export figure").click()
    download = dl.value
    print(f"download {time.monotonic() - t0:.2f} s")
    assert download.suggested_filename == "a_drive_frame00000_visualbackprop_monitor.png"
    data = Path(download.path()).read_bytes()
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[:2] == session.rendered.monitor.shape[:2]
    page.context.close()


def test_two_tabs_keep_independent_state(browser, explorer):
    """Scrubbing in one tab leaves the other tab's frame and image where they were."""
    page1, s1 = open_tab(browser, explorer)
    page2, s2 = open_tab(browser, explorer)
    src1 = monitor_src(page1)
    move_slider(page2, "Frame", "ArrowRight", 5)
    wait_for(lambda: s2.rendered.state.frame == 5, what="tab 2 at frame 5")
    wait_for(lambda: monitor_src(page2) != src1, what="tab 2's new image")
    assert s1.snapshot().frame == 0 and s1.rendered.state.frame == 0
    assert monitor_src(page1) == src1
    page1.context.close()
    page2.context.close()


def test_a_frame_shown_before_is_reused_by_this_tab_and_others_until_the_roi_changes(
    browser, explorer
):
    """Stepping back to a frame, or another tab stepping onto it, shows the very image prepared
    the first time (the shared frame cache, not a second read and analysis); a new ROI or saliency
    method is a new view and is prepared again."""
    from pilotnet.model.roi import Roi

    page, session = open_tab(browser, explorer)
    move_slider(page, "Frame", "ArrowRight", 3)
    wait_for(lambda: session.rendered.state.frame == 3, what="frame 3 rendered")
    shown = session.rendered.monitor
    move_slider(page, "Frame", "ArrowRight", 1)
    wait_for(lambda: session.rendered.state.frame == 4, what="frame 4 rendered")
    assert session.rendered.monitor is not shown
    move_slider(page, "Frame", "ArrowLeft", 1)
    wait_for(lambda: session.rendered.state.frame == 3, what="back at frame 3")
    assert session.rendered.monitor is shown
    page2, s2 = open_tab(browser, explorer)
    move_slider(page2, "Frame", "ArrowRight", 3)
    wait_for(lambda: s2.rendered.state.frame == 3, what="tab 2 at frame 3")
    assert s2.rendered.monitor is shown
    page2.context.close()
    roi = Roi(0.1, 0.4, 0.8, 0.5)
    session.update(roi_override=roi)
    wait_for(lambda: session.rendered.analysis.roi == roi, what="frame 3 with the new ROI")
    assert session.rendered.state.frame == 3
    with_roi = session.rendered.monitor
    assert np.abs(with_roi.astype(int) - shown).mean() > 1.0
    session.update(method="gradient")  # another method is another mask on the same frame
    wait_for(lambda: session.rendered.analysis.method == "gradient", what="the gradient's mask")
    assert np.abs(session.rendered.monitor.astype(int) - with_roi).mean() > 0.1
    page.context.close()


def test_a_broken_recording_gives_a_notification_and_the_server_keeps_answering(browser, explorer):
    """Opening the broken log shows its reason; other tabs and plain HTTP requests still work; a
    corrupt frame shows a placeholder saying why."""
    page, session = open_tab(browser, explorer)
    # Clicked in the DOM, not at screen coordinates: the software-WebGL warning toast may lie
    # over the narrow control panel.
    sid = widget_id(page, "Recording")
    page.locator(f'[id="{sid}"]').dispatch_event("click")  # opens the dropdown
    page.get_by_role("option", name="b_broken.mcap (unreadable)").dispatch_event("click")
    wait_for(lambda: session.snapshot().recording == 1, what="the broken log selected")
    page.get_by_text("not an MCAP file", exact=False).first.wait_for(timeout=15000)
    assert "not an MCAP file" in (session.rendered.error or "")
    with urllib.request.urlopen(explorer.url, timeout=10) as r:
        assert r.status == 200
    # A log whose first frame is corrupt opens; the frame shows a placeholder with the reason.
    page.locator(f'[id="{sid}"]').dispatch_event("click")
    page.get_by_role("option", name="c_corrupt_frame.mcap").dispatch_event("click")
    wait_for(lambda: (session.rendered.error or "").startswith("frame 0:"), what="the placeholder")
    assert "corrupt" in session.rendered.error
    # The placeholder is grey with yellow text, not a camera frame.
    grey = np.abs(session.rendered.monitor.astype(int) - (60, 60, 66)).sum(axis=2) < 10
    assert grey.mean() > 0.5
    page2, s2 = open_tab(browser, explorer)
    assert s2.rendered.error is None and s2.rendered.monitor is not None
    page.context.close()
    page2.context.close()


WS_PROBE_JS = """async ([url, protocol, wait_ms]) => new Promise((resolve) => {
  const ws = new WebSocket(url, [protocol]);
  let messages = 0;
  ws.binaryType = "arraybuffer";
  ws.onmessage = () => { messages += 1; };
  ws.onclose = (e) => resolve({code: e.code, messages});
  setTimeout(() => { resolve({code: null, messages}); ws.close(); }, wait_ms);
})"""


def probe_websocket(page, port: int, wait_ms: int) -> dict:
    """Open a websocket to the explorer from `page`'s own script; its close code (None: still
    open after `wait_ms`) and how many messages came."""
    import viser

    url = f"ws://127.0.0.1:{port}"
    return page.evaluate(WS_PROBE_JS, [url, f"viser-v{viser.__version__}", wait_ms])


def test_a_page_of_another_origin_is_refused_and_the_servers_own_page_is_not(browser, explorer):
    """A script on another site (http://evil.example.com, a test server on this machine) opens
    a websocket to the explorer on 127.0.0.1: it is closed as a policy violation before any
    message, and no tab is made for it. The same script on the explorer's own page stays
    connected and is sent the GUI."""
    import http.server
    import threading

    from app.access import REFUSED

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (the standard library's name)
            body = b"<html><body><p>a page of another site</p></body></html>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *_args):
            pass

    site = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    threading.Thread(target=site.serve_forever, daemon=True).start()
    context = browser.new_context()
    page = context.new_page()
    try:
        page.goto(f"http://evil.example.com:{site.server_address[1]}/")
        before = set(explorer.sessions)
        assert probe_websocket(page, explorer.port, 10000) == {"code": REFUSED, "messages": 0}
        time.sleep(0.5)
        assert set(explorer.sessions) == before, "a refused connection got a tab"
        page.goto(explorer.url)
        own = probe_websocket(page, explorer.port, 2000)
        assert own["code"] is None and own["messages"] > 0
    finally:
        context.close()
        site.shutdown()
        site.server_close()


def test_a_server_with_a_token_opens_a_tab_only_from_the_url_that_carries_it(browser, tmp_path):
    from app.server import Explorer

    ex = Explorer([write_drive(tmp_path / "t.mcap", n=3)], sensitive_model(), port=0, token="tk")
    try:
        context = browser.new_context()
        page = context.new_page()
        page.goto(f"http://127.0.0.1:{ex.port}")  # the address without the token
        time.sleep(3.0)
        assert not ex.sessions, "a tab without the token"
        page.goto(ex.url)
        wait_for(lambda: ex.sessions, what="a tab for the URL with the token")
        context.close()
    finally:
        ex.stop()


XSS_NAME = "<img src=x onerror=alert(1)>.mcap"


def test_a_recording_named_with_markup_shows_its_name_as_text(browser, tmp_path):
    """The recordings table (HTML), the ROI note (markdown) and the dropdown show the file's name
    as written; no element is made from it and no script runs."""
    from app.server import Explorer

    ex = Explorer([write_drive(tmp_path / XSS_NAME, n=3)], sensitive_model(), port=0)
    try:
        context = browser.new_context(viewport={"width": 1600, "height": 1000})
        page = context.new_page()
        dialogs: list[str] = []
        page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        page.goto(ex.url)
        page.get_by_text(XSS_NAME, exact=True).first.wait_for(timeout=30000)  # the table's cell
        page.get_by_text("ROI", exact=True).first.click()  # opens the ROI folder: its note
        page.get_by_text(f"{XSS_NAME}.roi.json").first.wait_for(timeout=10000)
        assert page.locator("img[src='x']").count() == 0
        assert not dialogs, f"a script ran: {dialogs}"
        context.close()
    finally:
        ex.stop()


def test_moving_a_shift_slider_brings_the_shift_test_tab_forward(browser, explorer):
    """On the Monitor tab, a key press on "Class 1 shift" shows the Shift test tab, where the
    shift is seen; the Frame slider leaves the tab alone."""
    page, session = open_tab(browser, explorer)
    shift_tab = page.get_by_role("tab", name="Shift test")
    monitor_tab = page.get_by_role("tab", name="Monitor")
    assert monitor_tab.get_attribute("aria-selected") == "true"
    move_slider(page, "Frame", "ArrowRight", 1)
    wait_for(lambda: session.snapshot().frame == 1, what="frame 1 on the server")
    assert monitor_tab.get_attribute("aria-selected") == "true"
    move_slider(page, "Class 1 shift", "ArrowRight", 1)
    wait_for(lambda: shift_tab.get_attribute("aria-selected") == "true", what="the Shift test tab")
    wait_for(lambda: session.snapshot().class1_shift == 1, what="the shift on the server")
    page.context.close()


def test_a_click_on_the_timeline_and_a_worth_a_look_entry_move_the_frame(browser, explorer):
    from app.timeline import WIDTH

    page, session = open_tab(browser, explorer)
    try:
        svg = page.locator("svg[data-pilotnet-timeline]").first
        svg.wait_for(timeout=60_000)  # computed in the background for this 12-frame log
        box = svg.bounding_box()
        page.mouse.click(box["x"] + 0.75 * box["width"], box["y"] + box["height"] / 2)
        wait_for(lambda: session.snapshot().frame == round(0.75 * 11), what="frame 8")
        marker = svg.locator("[data-marker]")
        wait_for(
            lambda: abs(float(marker.get_attribute("x1")) - 8 / 11 * WIDTH) < 0.5,
            what="the marker at frame 8",
        )
        page.get_by_text("Worth a look", exact=True).first.click()
        entries = page.get_by_role("button", name="frame ")
        entries.first.wait_for()
        target = int(entries.first.inner_text().split()[1].rstrip(":"))
        away = 11 if target < 6 else 0  # first move off the event's frame, by the timeline
        page.mouse.click(box["x"] + away / 11 * (box["width"] - 1), box["y"] + 5)
        wait_for(lambda: session.snapshot().frame == away, what=f"frame {away}")
        entries.first.click()
        wait_for(lambda: session.snapshot().frame == target, what=f"frame {target}")
    finally:
        page.context.close()


def test_a_link_reopens_the_view_and_the_address_follows_the_state(browser, explorer):
    import urllib.parse

    before = set(explorer.sessions)
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    view = "rec=a_drive.mcap&frame=7&method=gradient&c1=6&c2=-4&whole=0&dilation=20"
    try:
        page.goto(explorer.url + "?" + view)
        sid = wait_for(lambda: set(explorer.sessions) - before, what="a new session")
        session = explorer.sessions[next(iter(sid))]
        wait_for(lambda: session.snapshot().frame == 7, what="the link's frame", timeout=60)
        s = session.snapshot()
        assert (s.method, s.class1_shift, s.class2_shift, s.dilation_px) == ("gradient", 6, -4, 20)
        session.update(frame=3)  # as a user's move would: the address follows
        wait_for(
            lambda: (
                urllib.parse.parse_qs(
                    urllib.parse.urlsplit(page.evaluate("location.href")).query
                ).get("frame")
                == ["3"]
            ),
            what="the address with frame 3",
        )
        assert not errors, errors
    finally:
        context.close()
