"""Clicks in the app without a browser: the rays a click sends, traced to pixels (camera image or cloud), and the
picks re-lifted by the session every frame."""

from __future__ import annotations

import numpy as np
import pytest
from support import plane_depth

from kinedepth_viz.app.config import DisplayConfig
from kinedepth_viz.app.readout import read_pixel


@pytest.fixture(scope="module")
def app(tiny_plane_recording):
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    app = App(ReplaySession.open(tiny_plane_recording), port=0, robot_meshes="collision")
    yield app
    app.stop()


def test_before_the_first_frame_no_depth(app):
    assert app.last_result is None
    cam = app.session.camera
    assert app.click(cam.position_base, cam.T_base_cam[:3, 2]) is None
    assert "no depth here" in app.controls.readout.content


def test_a_click_on_the_camera_image_reads_that_pixel(app):
    app._show_frame(2, app.state.display)
    cam = app.session.camera
    app.state.update_display(show_frustum=True)
    d = app.scene.image_depth_m
    eye = cam.position_base + np.array([0.6, -0.4, 0.5])  # a viewer beside the camera
    for uv in ((10, 12), (80, 60), (150, 100)):
        p = cam.backproject([uv], [d])[0]  # the pixel's spot on the frustum's image plane
        assert app.pixel_at(eye, p - eye) == uv
    # beside the image: the ray then goes on to the cloud or the void, never to an image pixel
    p = cam.backproject([(-40.0, 60.0)], [d])[0]
    got = app.pixel_at(eye, p - eye)
    assert got is None or got != (0, 60)
    app.state.update_display(show_frustum=False)


def test_picks_are_re_lifted_with_each_frames_beta(app):
    cam = app.session.camera
    app.state.update_display(pick_mode="ruler", picks=())
    for uv in ((30, 90), (130, 100)):
        p = cam.backproject([uv], [1.0])[0]
        app._show_frame(2, app.state.display)
        assert app.click(cam.position_base, p - cam.position_base) is not None
    picks = app.state.display.picks
    assert len(picks) == 2
    gt = plane_depth(cam)
    for i in (3, 4):
        res = app.session.result(i, app.state.display)
        for uv, r in zip(picks, res.readouts):
            f = app.session.frame(i)
            want = read_pixel(uv, f.depth_rel, res.estimate, cam, f.depth_gt_m)
            assert r.depth_m == pytest.approx(want.depth_m) and r.gt_m == pytest.approx(
                float(gt[uv[1], uv[0]]), abs=1e-4
            )  # GT stored at 0.1 mm
        assert res.distance is not None and res.distance.gt_m > 0
    app.state.update_display(pick_mode="readout", picks=())


def test_the_void_clears_a_readout(app):
    cam = app.session.camera
    app._show_frame(2, app.state.display)
    app.click(cam.position_base, cam.backproject([(80, 60)], [1.0])[0] - cam.position_base)
    assert app.state.display.picks
    assert app.click(cam.position_base, -cam.T_base_cam[:3, 2]) is None  # behind the camera: nothing
    assert app.state.display.picks == () and "no depth here" in app.controls.readout.content
    assert DisplayConfig(picks=((1, 2), (3, 4), (5, 6))).clamped(has_gt=True).picks == ((3, 4), (5, 6))
