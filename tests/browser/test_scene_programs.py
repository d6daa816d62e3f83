"""Landmark colour updates in a real Chromium reuse the WebGL program of the landmark cloud.

viser's client builds a new point material for each colour update and disposes the old one;
without the scene's program keeper (``app/viewer/scene.py``) three.js freed the shader program
with it and linked it again for the next frame: one program link per colour update, 0.5-0.7 s
each with software WebGL, which held the page at about one frame per second. The counters are
kept inside the page (:data:`tests.browser.chromium.PAGE_COUNTERS_JS`).
"""

from __future__ import annotations

import time

import pytest

from tests.browser.chromium import CHROMIUM, CHROMIUM_ARGS, page_counters_script, unboosted_chromium

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed")

N_LANDMARKS = 3000


@pytest.mark.timeout(600)
def test_colour_updates_link_no_new_webgl_program():
    from app.viewer.app import InspectionViewer
    from tests.browser.stub_api import ServerThread, create_stub_app

    # Slow events: the page draws between updates even on a loaded machine.
    api = ServerThread(create_stub_app(event_dt=0.5, steps=400))
    viewer = InspectionViewer(api.url, port=0, render_hz=4).start()
    try:
        with playwright_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=unboosted_chromium(), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 640, "height": 400})
            page.add_init_script(page_counters_script(3 * N_LANDMARKS))
            page.goto(viewer.url, timeout=120_000)
            deadline = time.monotonic() + 180
            while not (viewer.sessions and all(s.ready for s in viewer.sessions.values())):
                assert time.monotonic() < deadline, "no viewer session"
                time.sleep(0.1)
            session = next(iter(viewer.sessions.values()))
            session.n_agents.value = 2
            session.n_landmarks.value = N_LANDMARKS
            session.run_from_gui()

            def counters() -> dict:
                return page.evaluate("window.__viewerCounters")

            # The first updates draw every kind of object once (each links its program).
            while counters()["shown"] < 3:
                assert time.monotonic() < deadline, f"no colour update drawn: {counters()}"
                page.wait_for_timeout(250)
            before = counters()
            while counters()["shown"] - before["shown"] < 8:
                assert time.monotonic() < deadline, f"colour updates stopped: {before} -> {counters()}"
                page.wait_for_timeout(250)
            after = counters()
            browser.close()
    finally:
        viewer.stop()
        api.stop()
    drawn = after["shown"] - before["shown"]
    links = after["links"] - before["links"]
    # Without the keeper: one link per drawn update (8 or more here).
    assert links <= 2, f"{links} WebGL program links for {drawn} colour updates drawn"
