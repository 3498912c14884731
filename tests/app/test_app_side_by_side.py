"""Side by side (a second method on the same frames) and the plots' cursor, without a browser.

Truth: the second method's β equals stepping its preset's estimator over the same cached observations;
its cloud equals back-projecting ``core.pipeline.metric_depth`` with that β.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from kinedepth_viz.app.config import DisplayConfig, EstimatorConfig, build_estimator


@pytest.fixture(scope="module")
def session(tiny_plane_recording):
    from kinedepth_viz.app.session import ReplaySession

    s = ReplaySession.open(tiny_plane_recording)
    yield s
    s.close()


def test_second_method_steps_like_its_estimator_alone(session):
    from kinedepth_viz.core.pipeline import metric_depth

    session.reset()
    disp = DisplayConfig(second_method="kf_disparity_slow", max_points=5_000, hide_rel_floor=False, max_depth_m=20.0)
    for i in range(4):
        res = session.result(i, disp)
    ref = build_estimator(EstimatorConfig(method="kf_disparity_slow"))
    ref.reset()
    for i in range(4):
        est = ref.step(session.estimator_obs(i, "keypoints"))
    assert res.second_method == "kf_disparity_slow"
    np.testing.assert_allclose(res.second_estimate.mean, est.mean, rtol=1e-10)
    full, _ = metric_depth(session.frame(3).depth_rel, est)
    p_ref, _ = session.camera.depth_to_points(full, stride=res.stride)
    np.testing.assert_allclose(res.second_points, p_ref, atol=1e-4)
    assert res.second_scene_error_m is not None and res.second_kp_error_m is not None
    # the first method is untouched by the second
    assert not np.allclose(res.second_estimate.mean[:2], res.estimate.mean[:2])
    off = session.result(3, DisplayConfig())
    assert off.second_method is None and off.second_points is None


def test_second_method_that_cannot_run_says_why(session):
    res = session.result(0, DisplayConfig(second_method="kf_disparity_plane"))  # no support plane here
    assert res.second_method is None and "support plane" in res.second_error


def test_side_by_side_in_the_app_and_the_plot_cursor(tiny_plane_recording):
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    app = App(ReplaySession.open(tiny_plane_recording), port=0, robot_meshes="collision")
    t = threading.Thread(target=app.run, daemon=True)
    try:
        app.state.set_playing(False)
        t.start()
        app.controls.second_method.value = "kf_slow"  # as the browser would

        def second_ready() -> bool:  # the second method's frame result, then its error curve from its re-run
            shown = app.last_result is not None and app.last_result.second_method == "kf_slow"
            err = app.plots.error.data
            return shown and app.plots.second_beta.visible and len(err) > 4 and bool(np.isfinite(err[4]).any())

        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not second_ready():
            time.sleep(0.05)
        assert app.scene.second_cloud.visible and app.plots.second_beta.visible
        assert "**second** `kf_slow`" in app.controls.numbers.content
        n = len(app.session)
        assert len(app.plots.second_beta.data[0]) == n and np.isfinite(app.plots.error.data[4]).any()
        app.controls.show_second.value = False
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and app.scene.second_cloud.visible:
            time.sleep(0.05)
        assert not app.scene.second_cloud.visible
        # the cursor: one marker, at the frame shown, on the β curve's value there
        app.state.seek(2)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and app.plots.cursor != 2:
            time.sleep(0.05)
        beta, now = np.asarray(app.plots.beta[0].data[1]), np.asarray(app.plots.beta[0].data[4])
        assert np.flatnonzero(np.isfinite(now)).tolist() == [2] and now[2] == beta[2]
    finally:
        app.stop()
        t.join(timeout=10)
