"""The live viewer in a real headless Chromium against the real app.

The app (API + worker + viser viewer) runs under uvicorn in a subprocess; Playwright drives
Debian's ``/usr/bin/chromium`` (Playwright's own browser download is not used). The test
opens the landing page, follows its link to the viewer, chooses a demo structure and small
parameters in the GUI, presses **Run plan**, opens a second tab mid-plan, waits for the plan
to finish, and judges the screenshots: the 3D scene is not blank and the landmarks turned
from mostly red (unseen) to mostly green (done) in both tabs.

Screenshots are written to ``test-artifacts/browser/`` (git-ignored; override with
``INSPECTION_PLANNER_ARTIFACTS``) and their paths printed.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from tests.support.live_server import ROOT, LiveServer, free_port

CHROMIUM = Path("/usr/bin/chromium")
playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed")

ARTIFACTS = Path(os.environ.get("INSPECTION_PLANNER_ARTIFACTS", ROOT / "test-artifacts")) / "browser"
RED = np.array([215, 38, 38])
GREEN = np.array([30, 170, 70])
VIEWPORT = {"width": 1150, "height": 720}
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist"]


def landmark_colour_shares(png: bytes) -> dict:
    """Share of the scene's pixels near the unseen red and the done green (of the pixels that
    are either), and how varied the picture is (distinct coarse colours)."""
    from PIL import Image
    import io

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3).astype(np.int32)
    near_red = np.linalg.norm(img - RED, axis=1) < 45
    near_green = np.linalg.norm(img - GREEN, axis=1) < 45
    both = max(int(near_red.sum() + near_green.sum()), 1)
    coarse = np.unique(img // 32, axis=0)
    background = np.all(img > 245, axis=1)
    return {"red": near_red.sum() / both, "green": near_green.sum() / both,
            "landmark_pixels": both, "colours": len(coarse), "non_background": 1 - background.mean()}


def scene_shot(page, name: str) -> bytes:
    """Save a screenshot of the page (for people to look at) and return the part showing the
    3D scene left of the control panel (the panel has its own red and green buttons)."""
    import io

    from PIL import Image

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.bring_to_front()  # a background tab gets no animation frames to capture ...
    page.wait_for_timeout(2500)  # ... and then fades newly shown objects in
    path = ARTIFACTS / f"{name}.png"
    png = page.screenshot(path=path, timeout=120_000)  # software WebGL on a busy machine is slow
    print(f"screenshot: {path}")
    title = page.get_by_text("Inspection planner", exact=True).first.bounding_box()
    img = Image.open(io.BytesIO(png))
    scale = img.width / page.viewport_size["width"]
    if title:
        img = img.crop((0, 0, int((title["x"] - 50) * scale), img.height))
    out = io.BytesIO()
    img.save(out, format="PNG")
    return out.getvalue()


def set_number(page, label: str, value) -> None:
    box = page.get_by_label(label, exact=True)
    box.fill(str(value))
    box.press("Tab")


def choose(page, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def open_folder(page, title: str) -> None:
    page.get_by_text(title, exact=True).first.click()


def dismiss_notifications(page) -> None:
    """Close viser's 'software WebGL' notice (it covers a corner of the scene)."""
    for button in page.locator(".mantine-Notification-closeButton").all():
        try:
            button.click(timeout=1000)
        except Exception:  # noqa: BLE001 - it may have closed itself
            pass


@pytest.fixture
def app_with_viewer(tmp_path):
    server = LiveServer(tmp_path / "data", viewer="true", viewer_port=str(free_port()))
    server.settings["port"] = str(server.port)  # the viewer reaches the API on this port
    server.viewer_url = f"http://127.0.0.1:{server.settings['viewer_port']}/"
    try:
        yield server.start()
    finally:
        server.stop()


@pytest.mark.timeout(300)
def test_plan_from_the_browser_turns_landmarks_from_red_to_green(app_with_viewer):
    server = app_with_viewer
    t0 = time.monotonic()

    def phase(name: str) -> None:
        print(f"[{time.monotonic() - t0:6.1f} s, load {os.getloadavg()[0]:.1f}] {name}")

    with playwright_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            # Landing page: what the product is, links to the viewer, the API docs, recent plans.
            page.goto(server.url + "/")
            assert "inspection planner" in page.title().lower()
            page.get_by_text("No plans yet").wait_for(timeout=15000)
            viewer_link = page.get_by_role("link", name="Open the live 3D viewer")
            page.wait_for_function("() => !document.getElementById('viewer-link').href.endsWith('#')")
            assert viewer_link.get_attribute("href") == server.viewer_url
            assert page.get_by_role("link", name="REST API documentation").get_attribute("href") == "/docs"
            page.screenshot(path=_artifact("landing.png"))

            phase("landing page checked")
            # The viewer, reached through the landing page's link.
            viewer_link.click()
            page.wait_for_url(server.viewer_url)
            page.get_by_text("Press Run plan", exact=False).wait_for(timeout=60000)
            phase("viewer ready")
            choose(page, "Structure", "thesis_sinusoid (demo)")
            set_number(page, "UAVs", 2)
            set_number(page, "Landmarks", 80)
            open_folder(page, "Perception (camera model)")
            choose(page, "Model", "ellipsoid")
            open_folder(page, "Vehicle limits")
            set_number(page, "min_clearance (m)", 0.5)
            set_number(page, "min_separation (m)", 0.5)
            open_folder(page, "inspection parameters")
            set_number(page, "C_star", 3)
            page.get_by_text("**80**", exact=False).or_(page.get_by_text("80 landmarks on")).wait_for(timeout=60000)
            phase("parameters set, preview shown")
            time.sleep(1.0)
            dismiss_notifications(page)
            before = landmark_colour_shares(scene_shot(page, "1-before"))
            assert before["non_background"] > 0.05 and before["colours"] > 8, before
            assert before["landmark_pixels"] > 500 and before["red"] > 0.9, before

            t_run = time.monotonic()
            page.get_by_role("button", name="Run plan").click()
            page.get_by_text("running", exact=False).first.wait_for(timeout=60000)
            # A second tab opened mid-plan catches up with the same scene.
            late = browser.new_page(viewport=VIEWPORT)
            late.goto(server.viewer_url)
            page.get_by_text("finished", exact=False).first.wait_for(timeout=180000)
            print(f"plan run from the GUI to 'finished' in {time.monotonic() - t_run:.1f} s wall")
            time.sleep(1.5)  # a few render ticks
            dismiss_notifications(page)
            dismiss_notifications(late)
            after = landmark_colour_shares(scene_shot(page, "2-after"))
            after_late = landmark_colour_shares(scene_shot(late, "3-after-second-tab"))
            print("colour shares before", before, "after", after, "second tab", after_late)
            assert after["non_background"] > 0.05 and after["colours"] > 8, after
            assert after["landmark_pixels"] > 500 and after["green"] > 0.8, after
            assert after_late["landmark_pixels"] > 500 and after_late["green"] > 0.8, after_late
            late.close()  # one tab less to render in software
            phase("plan finished and judged in both tabs")
            # Plots of the thesis kind, and the replay slider: back at t = 0 the landmarks are red.
            page.get_by_role("tab", name="Plots").click()
            time.sleep(1.0)
            page.screenshot(path=_artifact("4-plots.png"), timeout=120_000)
            page.get_by_role("tab", name="Replay").click()
            slider = page.get_by_role("slider").first
            slider.focus()
            slider.press("Home")
            time.sleep(1.5)
            replay_start = landmark_colour_shares(scene_shot(page, "5-replay-start"))
            slider.press("End")
            time.sleep(1.5)
            replay_end = landmark_colour_shares(scene_shot(page, "6-replay-end"))
            print("replay start", replay_start, "end", replay_end)
            assert replay_start["red"] > 0.9, replay_start
            assert replay_end["green"] > 0.8, replay_end
            phase("plots and replay checked")
            # The final state is on the landing page too.
            page.goto(server.url + "/")
            page.locator("td.state.succeeded").first.wait_for(timeout=15000)
        finally:
            browser.close()


def _artifact(name: str) -> str:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return str(ARTIFACTS / name)
