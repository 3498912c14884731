"""``export --html``: a self-contained HTML replay beside the ``.viser`` file, and it plays in a real browser."""

from __future__ import annotations

import base64
import re
import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")


def test_export_html_embeds_the_scene_recording(tiny_plane_recording, tmp_path, capsys):
    from kinedepth_viz.cli.main import run

    out = tmp_path / "demo.viser"
    assert (
        run(
            [
                "export",
                "--data",
                str(tiny_plane_recording),
                "--out",
                str(out),
                "--frames",
                "2",
                "--max-points",
                "2000",
                "--html",
            ]
        )
        == 0
    )
    html = (tmp_path / "demo.html").read_text()
    m = re.search(r'window.__VISER_EMBED_DATA__="([A-Za-z0-9+/=]+)"', html)
    assert m, "no embedded scene"
    # the embedded scene is a .viser recording of the same replay (same size as the file beside it, +-1 %)
    assert abs(len(base64.b64decode(m.group(1))) - out.stat().st_size) <= 0.01 * out.stat().st_size
    assert "demo.html" in capsys.readouterr().err
    # refused without --force the second time, in one line
    assert run(["export", "--data", str(tiny_plane_recording), "--out", str(out), "--html"]) != 0


@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed at /usr/bin/chromium")
def test_export_html_plays_from_disk(tiny_plane_recording, tmp_path):
    from test_app_browser import ARGS

    from kinedepth_viz.app.export import export_static

    sync_api = pytest.importorskip("playwright.sync_api")
    out = export_static(tiny_plane_recording, tmp_path / "r.viser", max_points=2_000, max_frames=2, html=True)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 640, "height": 480})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(out.with_suffix(".html").as_uri())
            page.wait_for_selector("canvas", timeout=30_000)
            time.sleep(4.0)
            assert not errors, errors
            import cv2
            import numpy as np

            img = cv2.imdecode(np.frombuffer(page.screenshot(path="/tmp/app_instrument_html.png"), np.uint8), 1)
            bg = np.median(img.reshape(-1, 3), axis=0)
            drawn = np.mean(np.abs(img.astype(int) - bg).max(axis=-1) > 40)
            assert drawn > 0.02, f"the replay drew nothing ({drawn:.3f} of the pixels)"
        finally:
            browser.close()
