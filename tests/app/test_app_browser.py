"""End to end in a real browser: Debian chromium driven by Playwright against the running app.

Pixels are read back from the browser with ``client.get_render`` (what the client's WebGL drew).
Skipped only when /usr/bin/chromium is missing. Never runs ``playwright install``.
"""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed at /usr/bin/chromium")


def wait_for(cond, timeout: float = 15.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def render(app) -> np.ndarray:
    client = next(iter(app.server.get_clients().values()))
    time.sleep(0.3)  # let the last scene update reach the browser
    return client.get_render(240, 320, timeout=20).astype(np.int16)


def changed(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(a - b).max(axis=-1) > 40))


@pytest.fixture(scope="module")
def app(tiny_plane_recording):
    from kinedepth_viz.app.config import DisplayConfig
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    session = ReplaySession.open(tiny_plane_recording)  # 6 frames, 160x120 (tests/conftest.py)
    # Collision meshes: ~2k triangles instead of ~135k keep software WebGL quick.
    app = App(session, port=0, display=DisplayConfig(point_size=0.02), robot_meshes="collision")
    t = threading.Thread(target=app.run, daemon=True)
    t.start()
    yield app
    app.stop()
    t.join(timeout=10)


@pytest.fixture(scope="module")
def page(app):
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{app.port}/")
        page.wait_for_selector("canvas", timeout=30_000)
        wait_for(lambda: len(app.server.get_clients()) == 1, 30, "the browser to connect")
        page.get_by_role("button", name="Play / pause").click()
        wait_for(lambda: not app.state.snapshot().playing, what="pause from the browser")
        time.sleep(3.0)  # meshes and the first clouds arrive
        yield page
        browser.close()


def test_robot_and_cloud_are_drawn(app, page):
    client = next(iter(app.server.get_clients().values()))
    client.camera.position = (1.3, 0.9, 1.0)  # close to the robot so it fills part of the render
    client.camera.look_at = (0.0, 0.0, 0.45)
    img = render(app)
    background = np.median(img.reshape(-1, 3), axis=0)
    assert np.mean(np.abs(img - background).max(axis=-1) > 40) > 0.05, "nothing drawn"

    # The synthetic table cloud can hide the arm: compare robot on/off with the cloud hidden.
    app.state.update_display(show_cloud=False)
    with_robot = render(app)
    app.state.update_display(show_robot=False)
    no_robot = render(app)
    app.state.update_display(show_robot=True, show_cloud=True)
    assert changed(img, with_robot) > 0.01, "hiding the cloud changed no pixels: cloud not drawn"
    assert changed(with_robot, no_robot) > 0.003, "hiding the robot changed no pixels: robot not drawn"


def test_cloud_toggle_from_the_browser_changes_pixels(app, page):
    before = render(app)
    page.get_by_role("tab", name="Display").click()
    page.get_by_label("Metric cloud", exact=True).click()
    wait_for(lambda: not app.state.display.show_cloud, what="cloud toggle to reach the server")
    after = render(app)
    assert changed(before, after) > 0.01, "toggling the cloud off changed no pixels"
    page.get_by_label("Metric cloud", exact=True).click()
    wait_for(lambda: app.state.display.show_cloud, what="cloud back on")
    page.get_by_role("tab", name="Replay").click()


def test_sigma_o_slider_reaches_the_estimator(app, page):
    old = app.session.config.sigma_o
    # viser labels the slider's root div (not labelable), so go through the label's "for" id.
    slider_id = page.locator("label", has_text=re.compile(r"^Σo$")).get_attribute("for")
    thumb = page.locator(f"[id='{slider_id}'] [role=slider]")
    thumb.focus()
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    wait_for(lambda: app.session.config.sigma_o > old * 1.5, what="Σo to reach the live estimator")
    assert app.session.estimator.config.sigma_o == pytest.approx(app.session.config.sigma_o)
    shown = float(thumb.get_attribute("aria-valuenow"))  # log10 Σo on the slider
    wait_for(lambda: app.session.config.sigma_o == pytest.approx(10**shown, rel=1e-6), what="the slider's final value")


def test_method_change_takes_effect(app, page):
    page.get_by_label("Method", exact=True).click()
    page.get_by_role("option", name="lsq", exact=True).click()
    wait_for(lambda: app.session.config.method == "lsq", what="method change")
    assert type(app.session.estimator).__name__ == "LsqEstimator"
    wait_for(
        lambda: app.tuner.latest()[1] is not None and app.tuner.latest()[1].config.method == "lsq",
        timeout=30,
        what="the re-run of the new method",
    )


def test_anchor_checkbox_shows_the_anchor_plots(app, page):
    page.get_by_label("Anchor to static scene", exact=True).click()
    wait_for(lambda: app.session.config.anchor, what="the anchoring to reach the live estimator")
    assert type(app.session.estimator).__name__ == "AnchoredEstimator"
    wait_for(
        lambda: (
            app.tuner.latest()[1] is not None
            and app.tuner.latest()[1].anchor is not None
            and app.plots.anchor_fit.visible
        ),
        timeout=30,
        what="the anchored re-run in the plots",
    )
    n = len(app.session)
    assert len(app.plots.anchor_fit.data[0]) == n and len(app.plots.anchor_inliers.data[1]) == n
    page.get_by_role("tab", name="Plots").click()
    title = page.get_by_text("anchor: r_t = s_t r_ref + d_t", exact=True)
    title.wait_for(state="visible", timeout=15_000)
    page.get_by_text("anchor: inlier fraction", exact=True).scroll_into_view_if_needed()
    status = app.plots.anchor_status
    wait_for(lambda: "**anchor** frame" in status.content and "whole recording:" in status.content, what="the status")
    page.get_by_text(re.compile(r"^anchor frame \d+: ")).wait_for(state="visible", timeout=15_000)
    time.sleep(1.0)  # let uPlot draw
    page.screenshot(path="/tmp/app_anchor.png")
    page.get_by_role("tab", name="Replay").click()
    page.get_by_label("Anchor to static scene", exact=True).click()
    wait_for(lambda: not app.session.config.anchor, what="anchoring off")
    wait_for(lambda: not app.plots.anchor_fit.visible, timeout=30, what="the anchor plots to go")
