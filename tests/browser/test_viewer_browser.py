"""The live viewer and the map page in a real headless Chromium against the real app.

The app (API + two plan workers + viser viewer) runs under uvicorn in a subprocess;
Playwright drives Debian's ``/usr/bin/chromium`` (Playwright's own browser download is not
used), without the thread boost root Chromium gives itself (:mod:`tests.browser.chromium`).
One test walks what two engineers do at once, in two browsers (separate sessions):

- A plans the wind turbine (orbit planner), B the sinusoid (inspection planner) and then
  runs a comparison: neither form changes the other, each follows its own plan to the end
  (B's scene shows its landmarks covered), the comparison takes over neither;
- replay is per browser: A plays (Pause with the pause icon) while B's replay stays put;
- A's Missions tab shows the per-UAV / sortie table and summary for the turbine, and a click
  on a row flies the camera to that waypoint; an export setting that makes every format
  refused keeps the refusals listed (with what to change) across tab switches;
- a new browser opens clean (default form, no plan, unseen red landmarks);
- the map page, with no tile server (every request outside the app is aborted and counted),
  draws a grid, the missions and the structure's footprint, and a click moves home into the
  export links;
- no console error and no failed request (favicon included) in any page.

Screenshots are written to ``test-artifacts/browser/`` (git-ignored; override with
``INSPECTION_PLANNER_ARTIFACTS``) and their paths printed.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

from tests.browser.chromium import CHROMIUM, CHROMIUM_ARGS, unboosted_chromium
from tests.support.live_server import ROOT, LiveServer, free_port

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed")

ARTIFACTS = Path(os.environ.get("INSPECTION_PLANNER_ARTIFACTS", ROOT / "test-artifacts")) / "browser"
VIEWPORT = {"width": 1024, "height": 640}
"""Small: software WebGL's cost grows with the pixels drawn."""
PLAN_FINISHED = re.compile(r"^Plan \w+ finished")
"""The status line of a followed plan that ended (parameter help mentions "unfinished")."""
PLAY_ICON, PAUSE_ICON = "svg.icon-tabler-player-play", "svg.icon-tabler-player-pause"


def landmark_colour_shares(png: bytes) -> dict:
    """Share of the scene's pixels in the unseen red and in the done green (of the pixels that
    are either), and how varied the picture is (distinct coarse colours). A pixel is red or
    green by the dominant channel (by 60 of 255 over the other two), so landmarks still
    fading in count too; the grey structure and grid, the blue cloud, yellow (partly) do not."""
    from PIL import Image
    import io

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3).astype(np.int32)
    r, g, b = img[:, 0], img[:, 1], img[:, 2]
    near_red = r - np.maximum(g, b) > 60
    near_green = g - np.maximum(r, b) > 60
    both = max(int(near_red.sum() + near_green.sum()), 1)
    coarse = np.unique(img // 32, axis=0)
    background = np.all(img > 245, axis=1)
    return {
        "red": near_red.sum() / both,
        "green": near_green.sum() / both,
        "landmark_pixels": both,
        "colours": len(coarse),
        "non_background": 1 - background.mean(),
    }


def scene_shot(page, name: str) -> bytes:
    """Save a screenshot of the page (for people to look at) and return the part showing the
    3D scene left of the control panel (the panel has its own red and green buttons)."""
    import io

    from PIL import Image

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.bring_to_front()  # a background tab gets no animation frames to capture ...
    dismiss_notifications(page)  # (viser's software-WebGL notice covers a corner)
    page.wait_for_timeout(2500)  # ... and then fades newly shown objects in
    path = ARTIFACTS / f"{name}.png"
    # software WebGL on a busy machine is slow; viser's "software WebGL" notice, when it
    # outlived the dismissal, is hidden (its orange bar would count as red)
    png = page.screenshot(path=path, timeout=120_000, style=".mantine-Notifications-root {visibility: hidden}")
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
            button.click(timeout=10_000)
        except Exception:  # noqa: BLE001 - it may have closed itself
            pass


class PageWatch:
    """Console errors and failed requests (network failures and HTTP errors) of pages."""

    def __init__(self):
        self.problems: list[str] = []
        self.outside: list[str] = []

    def attach(self, context, allowed_prefix: str) -> None:
        def route(r):
            if r.request.url.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:")):
                r.continue_()
            else:  # offline: nothing outside the app may be needed
                self.outside.append(r.request.url)
                r.abort()

        context.route("**/*", route)
        context.on("page", lambda page: self._watch(page))

    def _watch(self, page) -> None:
        page.on("console", lambda msg: msg.type == "error" and self.problems.append(f"console: {msg.text}"))
        page.on("pageerror", lambda exc: self.problems.append(f"page error: {exc}"))
        page.on("requestfailed", lambda req: self.problems.append(f"failed: {req.url} {req.failure}"))
        page.on("response", lambda resp: resp.status >= 400 and self._http_error(resp))

    def _http_error(self, resp) -> None:
        # An export refusal (409) is an answer the GUI shows, fetched by the viewer, not the page.
        self.problems.append(f"HTTP {resp.status}: {resp.url}")


@pytest.fixture
def app_with_viewer(tmp_path):
    # Two workers: A's and B's plans run side by side (B's comparison after one of them).
    server = LiveServer(tmp_path / "data", viewer="true", viewer_port=str(free_port()), map_tiles_url="", workers="2")
    server.settings["port"] = str(server.port)  # the viewer reaches the API on this port
    server.viewer_url = f"http://127.0.0.1:{server.settings['viewer_port']}/"
    try:
        yield server.start()
    finally:
        server.stop()


def open_viewers(server, *contexts):
    """A viewer tab in each context, loading side by side, each brought to the front in turn
    until it shows its form: viser connects a client from its render loop."""
    pages = []
    for context in contexts:
        page = context.new_page()
        page.bring_to_front()
        page.goto(server.viewer_url, wait_until="commit", timeout=120_000)
        pages.append(page)
    for page in pages:
        page.bring_to_front()
        page.get_by_text("Press Run plan", exact=False).wait_for(timeout=180_000)
    return pages


def field_value(page, label: str) -> str:
    return page.get_by_label(label, exact=True).input_value()


def shown_plan(page) -> str:
    """The id in the status line of the plan this page follows ("Plan <id> finished ...")."""
    return page.get_by_text(PLAN_FINISHED).first.text_content().split()[1]


EXPORTS_S = 240_000
"""Waits on export checks (ms): each uncached export is a child process at nice +10, tens of
seconds on a loaded 2-core machine."""


@pytest.mark.timeout(900)
def test_two_engineers_missions_refusals_and_map(app_with_viewer):
    server = app_with_viewer
    t0, cpu0 = time.monotonic(), time.process_time()

    def phase(name: str) -> None:
        print(f"[{time.monotonic() - t0:6.1f} s, load {os.getloadavg()[0]:.1f}] {name}")

    watch = PageWatch()
    chromium = unboosted_chromium()
    with playwright_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        # B in its own browser process: two viser canvases in one headless browser do not
        # both get animation frames, and viser connects a client from its render loop.
        browser_b = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            ctx_a, ctx_b = browser.new_context(viewport=VIEWPORT), browser_b.new_context(viewport=VIEWPORT)
            for ctx in (ctx_a, ctx_b):
                watch.attach(ctx, server.url)
                ctx.set_default_timeout(60_000)  # software WebGL on a loaded 2-core machine
            landing = ctx_a.new_page()
            with landing.expect_response(lambda r: r.url.endswith("/favicon.svg")) as favicon:
                landing.goto(server.url + "/", timeout=60_000)
            assert favicon.value.status == 200
            assert landing.get_by_role("link", name="Map: home and missions").get_attribute("href") == "/map"
            landing.close()
            a, b = open_viewers(server, ctx_a, ctx_b)
            phase("two viewers ready")
            # A sets up the turbine; B its own form. Neither sees the other's values.
            a.bring_to_front()
            choose(a, "Structure", "wind_turbine (demo)")
            choose(a, "Planner", "orbit")
            set_number(a, "UAVs", 2)
            set_number(a, "landmarks", 120)
            b.bring_to_front()
            set_number(b, "UAVs", 2)
            set_number(b, "landmarks", 40)
            assert field_value(b, "landmarks") == "40" and field_value(b, "UAVs") == "2"
            b.get_by_text("40 landmarks on", exact=False).wait_for()
            a.bring_to_front()
            assert field_value(a, "UAVs") == "2" and field_value(a, "landmarks") == "120"
            a.get_by_text("120 landmarks on", exact=False).wait_for()
            phase("forms set, previews shown")
            # Both run their own plan; B then compares planners on its scenario.
            a.get_by_role("button", name="Run plan").click()
            a.get_by_text("running (orbit", exact=False).first.wait_for()
            b.bring_to_front()
            b.get_by_role("button", name="Run plan").click()
            b.get_by_text("running (inspection", exact=False).first.wait_for()
            b.get_by_role("tab", name="Compare").click()
            b.get_by_role("button", name="Compare planners").click()
            b.get_by_text("Comparison", exact=False).first.wait_for()
            b.get_by_role("tab", name="Plan").click()
            # Each follows its own plan to the end; the comparison takes over neither.
            b.get_by_text(PLAN_FINISHED).first.wait_for(timeout=180_000)
            plan_b = shown_plan(b)
            assert b.get_by_role("button", name="Run plan").is_enabled()
            shares = landmark_colour_shares(scene_shot(b, "0-b-inspection-finished"))
            assert shares["landmark_pixels"] > 300 and shares["green"] > 0.8, shares  # B's own plan, covered
            a.bring_to_front()
            a.get_by_text(PLAN_FINISHED).first.wait_for(timeout=180_000)
            plan_a = shown_plan(a)
            assert plan_a != plan_b
            phase(f"A's plan {plan_a} and B's plan {plan_b} finished while B compares")
            # Replay is per browser: A plays, B's replay does not move.
            a.get_by_role("tab", name="Replay").click()
            assert a.get_by_text(f"Plan {plan_a} (orbit)").count() == 1
            a.get_by_role("button", name="Play", exact=True).click()
            a.get_by_role("button", name="Pause", exact=True).locator(PAUSE_ICON).wait_for()  # label and icon
            b.bring_to_front()
            b.get_by_role("tab", name="Replay").click()
            assert b.get_by_text(f"Plan {plan_b} (inspection)").count() == 1
            assert b.get_by_role("button", name="Play", exact=True).is_enabled()
            assert b.get_by_role("button", name="Pause", exact=True).count() == 0
            b.close()
            a.bring_to_front()
            if a.get_by_role("button", name="Pause", exact=True).count():  # the replay may have ended
                a.get_by_role("button", name="Pause", exact=True).click()
            a.get_by_role("button", name="Play", exact=True).locator(PLAY_ICON).wait_for()
            a.get_by_role("button", name="Show final state").click()
            phase("replays independent")
            # A's Missions tab: the table and summary for the turbine; a row flies the camera.
            a.get_by_role("tab", name="Missions").click()
            a.get_by_text("can be exported", exact=False).first.wait_for(timeout=EXPORTS_S)
            a.get_by_text("UAV 0 · sortie 1", exact=False).first.wait_for()
            assert a.get_by_text("UAV 1 · sortie 1", exact=False).count() >= 1
            assert a.locator("table tr").count() > 10
            a.locator("tr[data-uav='1'][data-k='3']").first.click()
            a.get_by_text("UAV 1 sortie 1 waypoint 3", exact=False).first.wait_for()
            a.get_by_text("UAV 1 · sortie 1", exact=False).first.scroll_into_view_if_needed()
            scene_shot(a, "1-missions-turbine")
            # An export setting that refuses every format: the refusals stay listed.
            a.get_by_role("tab", name="Plan").click()
            open_folder(a, "Mission export settings")
            set_number(a, "altitude_max (m)", 40)
            a.get_by_role("tab", name="Missions").click()
            a.get_by_role("button", name="Check exports again").click()
            a.get_by_text("refused", exact=False).first.wait_for(timeout=EXPORTS_S)
            a.get_by_role("tab", name="Replay").click()
            a.get_by_role("tab", name="Missions").click()
            assert a.get_by_text("refused", exact=False).count() >= 1
            assert a.get_by_text("altitude_max", exact=False).count() >= 1  # what to change
            a.get_by_role("button", name="Check exports again").scroll_into_view_if_needed()
            scene_shot(a, "2-export-refusals")
            phase("missions and refusals checked")
            # A new browser opens clean (in B's browser process, now without a viewer tab:
            # a second viser canvas beside A's took minutes to connect).
            ctx_c = browser_b.new_context(viewport=VIEWPORT)
            watch.attach(ctx_c, server.url)
            ctx_c.set_default_timeout(60_000)
            (c,) = open_viewers(server, ctx_c)
            assert field_value(c, "UAVs") == "3" and field_value(c, "landmarks") == "2000"
            assert c.get_by_text(PLAN_FINISHED).count() == 0
            assert c.get_by_text(plan_a, exact=False).count() == 0
            c.get_by_text("2000 landmarks on", exact=False).wait_for()
            shares = landmark_colour_shares(scene_shot(c, "3-new-browser-clean"))
            assert shares["landmark_pixels"] > 300 and shares["red"] > 0.9, shares  # a preview: nothing seen yet
            ctx_c.close()
            phase("new browser clean")
            # The map page, offline: grid, missions, footprint; a click moves home.
            plan_id = server_plan_id(server, plan_a)
            a.close()
            m = ctx_a.new_page()
            m.bring_to_front()
            m.goto(f"{server.url}/map?plan={plan_id}&lat=59.3470&lon=18.0730&alt=20", timeout=60_000)
            m.get_by_text("UAV mission(s)", exact=False).wait_for()
            assert m.locator("path.mission").count() == 2 and m.locator("path.footprint").count() == 1
            assert m.locator("#map canvas").count() > 0  # the grid tiles
            before = m.get_by_role("link", name=".plan").get_attribute("href")
            box = m.locator("#map").bounding_box()
            m.mouse.click(box["x"] + box["width"] * 0.2, box["y"] + box["height"] * 0.3)
            after = m.get_by_role("link", name=".plan").get_attribute("href")
            assert before != after and "home=" in after
            m.wait_for_timeout(500)
            m.screenshot(path=_artifact("4-map-offline.png"))
            print(f"screenshot: {_artifact('4-map-offline.png')}")
            phase(f"map page checked (test process CPU {time.process_time() - cpu0:.1f} s)")
        except Exception:
            for k, page in enumerate(p for br in (browser, browser_b) for ctx in br.contexts for p in ctx.pages):
                try:
                    page.bring_to_front()
                    page.screenshot(path=_artifact(f"failure-{k}.png"), timeout=30_000)
                except Exception:  # noqa: BLE001 - best effort
                    pass
            raise
        finally:
            browser.close()
            browser_b.close()
    assert watch.outside == [], watch.outside
    assert watch.problems == [], watch.problems


def server_plan_id(server, prefix: str) -> str:
    """The full id of the plan whose shown id is ``prefix``."""
    import httpx

    items = httpx.get(f"{server.url}/api/plans", params={"limit": 10}, trust_env=False).json()["items"]
    return next(p["id"] for p in items if p["id"].startswith(prefix))


def _artifact(name: str) -> str:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return str(ARTIFACTS / name)
