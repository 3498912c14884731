"""The app as a measuring instrument, in a real browser (Debian chromium + Playwright): clicks in the 3D view
read depth, two picks measure a distance, colours and settings reach the rendered pixels and survive a reload.

The browser's camera is put at the recording's camera ("View from camera"), so a known pixel of the recording
is clicked at the canvas position the browser's own camera projects it to. Truth: the recording's GT depth and
intrinsics; the depth the app reads is checked against ``core.pipeline.metric_depth`` called directly.
"""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest
from support import DEMO
from test_app_browser import ARGS, CHROMIUM, changed, render, wait_for

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed at /usr/bin/chromium")
FRAME = 3
TABLE = 14  # the demo's seg label of the table


@pytest.fixture(scope="module")
def demo4(tmp_path_factory):
    from kinedepth_viz.io.recording.reader import Recording
    from kinedepth_viz.io.recording.writer import RecordingWriter

    src = Recording.open(DEMO)
    out = tmp_path_factory.mktemp("instr") / "demo4"
    with RecordingWriter(out, src.meta) as w:
        for i in range(4):
            w.append(src[i])
    return out


@pytest.fixture(scope="module")
def app(demo4):
    from kinedepth_viz.app.config import DisplayConfig
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    session = ReplaySession.open(demo4, mesh_kind="collision")
    app = App(session, port=0, display=DisplayConfig(point_size=0.01), robot_meshes="collision")
    app.state.set_playing(False)
    app.state.seek(FRAME)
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
        wait_for(lambda: app.last_result is not None and app.last_result.index == FRAME, 30, "frame shown")
        time.sleep(2.0)
        yield page
        browser.close()


def client(app):
    return next(iter(app.server.get_clients().values()))


def screen_of(page, app, p_world) -> tuple[float, float]:
    """Page coordinates where the browser's camera draws world point ``p_world`` (OpenCV-convention camera)."""
    import viser.transforms as vtf

    cam = client(app).camera
    R = vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
    pc = R.T @ (np.asarray(p_world, float) - np.asarray(cam.position))
    box = page.locator("canvas").first.bounding_box()
    f = (box["height"] / 2) / np.tan(cam.fov / 2)
    return box["x"] + box["width"] / 2 + f * pc[0] / pc[2], box["y"] + box["height"] / 2 + f * pc[1] / pc[2]


def view_from_camera(page, app):
    page.get_by_role("tab", name="Display").click()
    page.get_by_role("button", name="View from camera").click()
    pos = app.scene.camera_view()[0]
    wait_for(lambda: np.allclose(client(app).camera.position, pos, atol=1e-3), what="the browser at the camera")
    time.sleep(0.5)


def table_pixels(app) -> np.ndarray:
    f = app.session.frame(FRAME)
    v, u = np.nonzero(np.asarray(f.seg) == TABLE)
    return np.stack([u, v], 1)


def click_pixel(page, app, uv):
    cam = app.session.camera
    p = cam.backproject([uv], [1.0])[0]  # any point on the pixel's ray
    x, y = screen_of(page, app, p)
    page.mouse.click(x, y)


def test_click_on_a_table_pixel_reads_its_depth(app, page):
    from kinedepth_viz.core.pipeline import metric_depth

    view_from_camera(page, app)
    page.get_by_role("tab", name="Measure").click()
    tp = table_pixels(app)
    uv = tuple(int(x) for x in tp[len(tp) // 2])
    click_pixel(page, app, uv)
    wait_for(lambda: app.state.display.picks != (), what="the click to reach the server")
    wait_for(lambda: app.last_result.readouts and app.last_result.readouts[0] is not None, what="the readout")
    r = app.last_result.readouts[0]
    assert abs(r.uv[0] - uv[0]) <= 3 and abs(r.uv[1] - uv[1]) <= 3, (r.uv, uv)
    f = app.session.frame(FRAME)
    assert f.seg[r.uv[1], r.uv[0]] == TABLE
    z, s = metric_depth(
        np.asarray(f.depth_rel, np.float64)[r.uv[1] : r.uv[1] + 1, r.uv[0] : r.uv[0] + 1], app.last_result.estimate
    )
    assert r.depth_m == pytest.approx(float(z[0, 0]), rel=1e-4) and r.sigma_m == pytest.approx(float(s[0, 0]), rel=1e-3)
    gt = float(f.depth_gt_m[r.uv[1], r.uv[0]])
    assert r.gt_m == pytest.approx(gt)
    assert abs(r.depth_m - gt) <= 3 * r.sigma_m + 0.01, (r.depth_m, gt, r.sigma_m)  # within the method's error
    page.get_by_text(re.compile(r"metric depth \d+\.\d{3} ± \d+\.\d{3} m")).wait_for(state="visible", timeout=10_000)
    page.get_by_text(re.compile(r"GT depth")).wait_for(state="visible", timeout=10_000)
    assert app.scene.picks.visible
    np.testing.assert_allclose(app.scene.picks.points[0], r.point_base, atol=1e-4)
    time.sleep(0.5)
    page.screenshot(path="/tmp/app_instrument_readout.png")


def test_bad_clicks_say_no_depth_here(app, page):
    page.get_by_role("tab", name="Measure").click()
    c = client(app)
    back = -app.session.camera.T_base_cam[:3, 2]
    c.camera.look_at = np.asarray(c.camera.position) + 2 * back + np.array([0.0, 0.0, 2.0])  # behind, up: the void
    time.sleep(0.5)
    box = page.locator("canvas").first.bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    wait_for(lambda: app._missed_click, what="the void click to reach the server")
    page.get_by_text("no depth here").first.wait_for(state="visible", timeout=10_000)
    assert app.state.display.picks == ()
    # off the image with the camera drawn: no pixel either
    assert app.pixel_at(app.session.camera.position_base, -app.session.camera.T_base_cam[:3, 2]) is None


def test_ruler_distance_against_gt(app, page):
    cam = app.session.camera
    view_from_camera(page, app)
    page.get_by_role("tab", name="Measure").click()
    page.get_by_label("Click", exact=True).click()
    page.get_by_role("option", name="ruler", exact=True).click()
    wait_for(lambda: app.state.display.pick_mode == "ruler", what="ruler mode")
    tp = table_pixels(app)
    a = tuple(int(x) for x in tp[np.argmin(tp[:, 0])] + [6, 0])
    b = tuple(int(x) for x in tp[np.argmax(tp[:, 0])] - [6, 0])
    click_pixel(page, app, a)
    wait_for(lambda: len(app.state.display.picks) == 1, what="first pick")
    click_pixel(page, app, b)
    wait_for(lambda: app.last_result.distance is not None, what="the distance")
    d = app.last_result.distance
    ra, rb = app.last_result.readouts
    gt = app.session.frame(FRAME).depth_gt_m
    g = cam.backproject([ra.uv, rb.uv], [gt[ra.uv[1], ra.uv[0]], gt[rb.uv[1], rb.uv[0]]])
    d_gt = float(np.linalg.norm(g[0] - g[1]))
    assert d.gt_m == pytest.approx(d_gt, rel=1e-5)
    assert d.distance_m == pytest.approx(float(np.linalg.norm(ra.point_base - rb.point_base)))
    assert abs(d.distance_m - d_gt) <= 3 * d.sigma_m + 0.02, (d, d_gt)
    page.get_by_text(re.compile(r"distance \d+\.\d{3} ± \d+\.\d{3} m \(GT")).wait_for(state="visible", timeout=10_000)
    assert app.scene.ruler.visible and app.scene.ruler_label.visible
    time.sleep(0.5)
    page.screenshot(path="/tmp/app_instrument_ruler.png")


def test_colormap_changes_pixels_and_survives_a_reload(app, page):
    app.state.update_display(color_mode="depth", picks=())
    view_from_camera(page, app)
    before = render(app)
    page.get_by_label("Colormap", exact=True).click()
    page.get_by_role("option", name="grey", exact=True).click()
    wait_for(lambda: app.state.display.colormap == "grey", what="the colormap to reach the server")
    time.sleep(0.5)
    after = render(app)
    assert changed(before, after) > 0.05, "changing the colormap changed no pixels"
    page.screenshot(path="/tmp/app_instrument_grey.png")
    page.reload()
    page.wait_for_selector("canvas", timeout=30_000)
    wait_for(lambda: len(app.server.get_clients()) == 1, 30, "the browser to reconnect")
    time.sleep(3.0)  # the panel is rebuilt from the server's state
    page.get_by_role("tab", name="Display").click(force=True)
    assert page.get_by_label("Colormap", exact=True).input_value() == "grey"
    assert app.state.display.colormap == "grey" and app.state.display.color_mode == "depth"


def test_second_method_cloud_appears_and_disappears_with_its_toggle(app, page):
    view_from_camera(page, app)
    app.state.update_display(show_cloud=False, picks=())  # only the second cloud can change pixels
    page.get_by_role("tab", name="Replay").click()
    page.get_by_label("Second method", exact=True).click()
    page.get_by_role("option", name="kf_disparity_slow", exact=True).click()
    wait_for(lambda: app.state.display.second_method == "kf_disparity_slow", what="the second method")
    wait_for(lambda: app.scene.second_cloud.visible, 30, "the second cloud")
    page.get_by_text(re.compile(r"second kf_disparity_slow β \[")).first.wait_for(state="visible", timeout=15_000)
    shown = render(app)
    page.screenshot(path="/tmp/app_instrument_second.png")
    page.get_by_label("Second cloud", exact=True).click()
    wait_for(lambda: not app.scene.second_cloud.visible, what="the toggle to hide it")
    hidden = render(app)
    assert changed(shown, hidden) > 0.05, "hiding the second cloud changed no pixels"
    blue = np.mean((shown[..., 2] > shown[..., 0] + 60) & (shown[..., 2] > shown[..., 1] + 30))
    assert blue > 0.05, f"the second cloud is not drawn in its colour ({blue:.3f} of the pixels blue)"
    page.get_by_label("Second cloud", exact=True).click()
    wait_for(lambda: app.scene.second_cloud.visible, what="the toggle to show it again")
    app.state.update_display(show_cloud=True)


def test_seek_buttons_jump_to_where_a_curve_peaks(app, page):
    wait_for(lambda: app.plots._res is not None, 60, "the re-run's curves")
    res = app.plots._res
    worst = {"max scene error": int(np.nanargmax(res.scene_error_m)), "max NIS": int(np.nanargmax(res.nis))}
    page.get_by_role("tab", name="Replay").click(no_wait_after=True)
    for label, frame in worst.items():
        app.state.seek((frame + 1) % len(res.t))  # start elsewhere (paused: see the note below)
        page.get_by_role("button", name=label, exact=True).click(no_wait_after=True)
        wait_for(lambda f=frame: app.state.snapshot().frame == f, 15, f"the seek to {label}")
    page.screenshot(path="/tmp/app_instrument_seek.png")
    # A seek pauses. (Not clicked while playing: under load, Playwright's locator found no stable button during
    # playback here, in either tab; the callback is what the click runs.)
    app.state.set_playing(True)
    app._seek_to("max NIS")
    assert not app.state.playing and app.state.snapshot().frame == worst["max NIS"]
    app.state.seek(FRAME)
