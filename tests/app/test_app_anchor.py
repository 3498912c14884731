"""The app's "Anchor to static scene" option against the anchoring stepped by hand, the loop, the plots.

The recording (``support.make_recording``) is the plane z = 0 seen by a fixed camera, so every pixel is
static; its relative depth is the exact disparity under a known per-frame flicker, r_t = s_t / GT + d_t,
and from frame ``BUMP`` on the image is flipped upside down (a camera bump: the alignment must fail
once and re-anchor). Truth is computed another way: ``StaticAnchor`` + ``RobotMask`` +
``KeypointProjector`` + ``AnchoredEstimator`` stepped by hand on the full-resolution frames, and the
flicker the anchor must recover.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support import make_recording

N, BUMP = 10, 6


def flicker(i: int) -> tuple[float, float]:
    """(s_t, d_t) of frame i relative to frame 0."""
    return (1.0, 0.0) if i == 0 else (1.0 + 0.15 * np.sin(1.3 * i), 0.04 * np.cos(0.7 * i) - 0.04)


def rel_of(i: int, disparity: np.ndarray) -> np.ndarray:
    s, d = flicker(i)
    return s * (disparity if i < BUMP else np.flipud(disparity)) + d


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("anchor") / "rec", frames=N, rel_of=rel_of)


@pytest.fixture(scope="module")
def session(rec):
    from kinedepth_viz.app.session import ReplaySession

    s = ReplaySession.open(rec)
    yield s
    s.close()


def by_hand(rec: Path, session, config) -> tuple[np.ndarray, list]:
    """(T, P) β and the fits of the anchoring stepped by hand on the recording's full frames."""
    from kinedepth_viz.app.config import build_estimator
    from kinedepth_viz.core.anchoring import StaticAnchor
    from kinedepth_viz.core.estimators.anchored import AnchoredEstimator
    from kinedepth_viz.io.recording.reader import Recording
    from kinedepth_viz.observe.keypoints import KeypointProjector
    from kinedepth_viz.observe.robot_mask import RobotMask

    frames = Recording.open(rec)
    anchor, mask = StaticAnchor(), RobotMask(session.robot)
    projector = KeypointProjector(session.robot, session.spec)
    estimator = AnchoredEstimator(build_estimator(dataclasses.replace(config, anchor=False)))
    estimator.reset()
    betas, fits = [], []
    for i in range(len(frames)):
        f = frames[i]
        fit = anchor.update(f.depth_rel, mask(f.q, f.camera, stride=anchor.stride(f.camera.height, f.camera.width)))
        obs = dataclasses.replace(projector.observe(f.q, f.camera, f.depth_rel), anchor=fit)
        betas.append(estimator.step(obs).mean)
        fits.append(fit)
    return np.array(betas), fits


def live_betas(session, config) -> np.ndarray:
    session.set_config(config)
    session.reset()
    return np.array([session.result(i).estimate.mean for i in range(len(session))])


# ----------------------------------------------------------------------------- the session and the re-run
@pytest.mark.parametrize("method", ["kf", "kf_disparity"])
def test_anchored_session_and_rerun_equal_the_anchoring_stepped_by_hand(rec, session, method):
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.tuning import Tuner
    from kinedepth_viz.core.estimators.anchored import AnchoredEstimator

    cfg = EstimatorConfig(method=method, anchor=True)
    want, fits = by_hand(rec, session, cfg)
    got = live_betas(session, cfg)
    assert isinstance(session.estimator, AnchoredEstimator)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # The flicker is what the anchor measured: s_t, d_t up to the float16 storage of depth_rel.
    for i, fit in enumerate(fits):
        assert fit.status == ("reference" if i == 0 else "reanchored" if i == BUMP else "anchored"), (i, fit)
        if 0 < i < BUMP:
            np.testing.assert_allclose((fit.scale, fit.shift), flicker(i), atol=2e-3)
    assert "alignment failed" in fits[BUMP].reason
    # Seeking back and forth (restart, catch-up over skipped frames) gives the same numbers.
    session.reset()
    for i in (7, 2, 9, 3):
        np.testing.assert_allclose(session.result(i).estimate.mean, want[i], rtol=1e-12, atol=1e-12)
        assert session.result(i).anchor.status == fits[i].status
    tuner = Tuner(session)
    try:
        res = tuner.wait(tuner.submit(cfg), timeout=60)
    finally:
        tuner.stop()
    assert res is not None and res.anchor is not None
    np.testing.assert_allclose(res.beta, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(res.anchor.scale, [f.scale for f in fits])
    np.testing.assert_array_equal(res.anchor.shift, [f.shift for f in fits])
    np.testing.assert_array_equal(res.anchor.inlier_frac, [f.inlier_frac for f in fits])
    assert res.anchor.status == tuple(f.status for f in fits)
    assert res.anchor.frames("reanchored") == [BUMP]
    assert res.anchor.to_json()["status"][BUMP] == "reanchored"


def test_turning_anchoring_off_restores_the_plain_numbers_exactly(session):
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.tuning import Tuner

    plain_cfg = EstimatorConfig()
    plain = live_betas(session, plain_cfg)
    anchored = live_betas(session, plain_cfg.replace(anchor=True))
    assert np.abs(anchored - plain).max() > 1e-3  # the anchoring did change β
    again = live_betas(session, plain_cfg)
    np.testing.assert_array_equal(again, plain)
    assert session.result(3).anchor is None
    tuner = Tuner(session)
    try:
        runs = [tuner.wait(tuner.submit(c), timeout=60) for c in (plain_cfg, plain_cfg.replace(anchor=True), plain_cfg)]
    finally:
        tuner.stop()
    assert runs[0].anchor is None and runs[2].anchor is None and runs[1].anchor is not None
    np.testing.assert_array_equal(runs[2].beta, runs[0].beta)
    np.testing.assert_array_equal(runs[0].beta, plain)


def test_config_field_is_a_flag():
    from kinedepth_viz.app.config import EstimatorConfig

    assert EstimatorConfig().anchor is False  # off by default: today's behaviour
    assert EstimatorConfig(anchor=np.True_).clamped().anchor is True
    assert EstimatorConfig(anchor="false").clamped().anchor is False  # never a truthy string


def test_status_line_says_why():
    from kinedepth_viz.app.anchor import status_line
    from kinedepth_viz.core.anchoring import AnchorFit

    nan = float("nan")
    gone = AnchorFit(nan, nan, np.full((2, 2), nan), "unavailable", 0, reason="relative depth is not finite anywhere")
    assert status_line(gone) == "unavailable: relative depth is not finite anywhere"
    ok = AnchorFit(1.02, -0.01, np.zeros((2, 2)), "anchored", 0, inlier_frac=0.93)
    assert status_line(ok) == "anchored: s = 1.02, d = -0.01, 93 % inliers"
    assert status_line(None) == ""


# ----------------------------------------------------------------------------- the app
def run_until(app, cond, what: str, timeout: float = 60.0) -> None:
    """Run the loop (also while paused) until ``cond()``."""
    stop = threading.Event()
    t = threading.Thread(target=app.run, kwargs={"stop_event": stop}, daemon=True)
    t.start()
    deadline = time.monotonic() + timeout
    try:
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.05)
    finally:
        stop.set()
        t.join(timeout=30)
    assert not t.is_alive(), "loop did not finish"


def rerun_done(app, **config) -> bool:
    """The newest re-run has these settings and the plots show it."""
    gen, res = app.tuner.latest()
    return (
        res is not None
        and not app.tuner.busy
        and all(getattr(res.config, k) == v for k, v in config.items())
        and app._plot_generation == gen
    )


@pytest.fixture()
def app(session):
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.server import App

    session.set_config(EstimatorConfig())
    app = App(session, port=0, robot_meshes="collision")
    app.state.set_playing(False)
    yield app
    app.stop()


def test_checkbox_anchors_and_the_plots_get_one_point_per_frame(app, session):
    from kinedepth_viz.core.estimators.anchored import AnchoredEstimator

    p = app.plots
    run_until(app, lambda: rerun_done(app, anchor=False), "the opening re-run")
    assert not p.anchor_fit.visible and not p.anchor_inliers.visible and not p.anchor_status.visible
    plain = app.tuner.latest()[1].beta
    app.controls.anchor.value = True  # what a click does: the callback writes the state
    assert app.state.config.anchor
    run_until(app, lambda: rerun_done(app, anchor=True), "the anchored re-run")
    assert isinstance(session.estimator, AnchoredEstimator)
    res = app.tuner.latest()[1]
    assert p.anchor_fit.visible and p.anchor_inliers.visible and p.anchor_status.visible
    t, s, d = (np.asarray(a) for a in p.anchor_fit.data)
    assert len(t) == len(s) == len(d) == N and len(p.anchor_inliers.data[1]) == N
    np.testing.assert_array_equal(s, res.anchor.scale)
    np.testing.assert_array_equal(d, res.anchor.shift)
    np.testing.assert_array_equal(np.asarray(p.anchor_inliers.data[1]), res.anchor.inlier_frac)
    np.testing.assert_allclose(s[1:BUMP], [flicker(i)[0] for i in range(1, BUMP)], atol=2e-3)
    assert "anchored to the static scene" in app.controls.rerun_info.content
    # The status line follows the shown frame and gives the reason of a re-anchoring.
    app.state.seek(BUMP)
    run_until(app, lambda: f"frame {BUMP}: re-anchored" in p.anchor_status.content, "the status of the bump")
    line = p.anchor_status.content.splitlines()[0]
    assert "alignment failed:" in line and "% inliers" in line, line
    assert f"re-anchored at 1 frame ({BUMP})" in p.anchor_status.content
    assert "**anchor** re-anchored: alignment failed" in app.controls.numbers.content
    app.state.seek(2)
    run_until(app, lambda: "frame 2: anchored: s = " in p.anchor_status.content, "the status of frame 2")
    # Off again: the plain estimator's numbers, exactly; the anchor plots go.
    app.controls.anchor.value = False
    run_until(app, lambda: rerun_done(app, anchor=False), "the plain re-run")
    np.testing.assert_array_equal(app.tuner.latest()[1].beta, plain)
    assert not p.anchor_fit.visible and not p.anchor_status.visible
    assert not isinstance(session.estimator, AnchoredEstimator)


@pytest.mark.parametrize(
    ("first", "second"),
    [({"regressor": "power"}, {"anchor": True}), ({"anchor": True}, {"regressor": "power"})],
    ids=["anchor-last", "regressor-last"],
)
def test_a_family_that_cannot_be_anchored_is_refused_in_one_line(app, session, first, second):
    c = app.controls

    def click(**values) -> None:  # what the browser does: the callbacks write the state
        for name, value in values.items():
            getattr(c, name).value = value

    click(method="lsq", **first)  # a per-frame fit takes any family (a KF would refuse power itself)
    run_until(app, lambda: rerun_done(app, method="lsq", **first), "the first change")
    before, shown = session.config, app.frames_shown
    assert app.state.config == before
    click(**second)
    run_until(app, lambda: "settings rejected" in c.rerun_info.content, "the refusal")
    msg = c.rerun_info.content
    assert "\n" not in msg and "anchor to static scene: lsq with the power regressor cannot be anchored" in msg, msg
    assert session.config == before and app.state.config == before  # the state goes back to what runs
    assert (c.anchor.value, c.regressor.value) == (before.anchor, before.regressor)  # and so do the controls
    app.state.seek(4)
    run_until(app, lambda: app.frames_shown > shown, "a frame after the refusal")
    assert app.frames_failed == 0
    app.state.update_config(sigma_o=0.01)  # the next change applies on top of what the session runs
    run_until(app, lambda: session.config.sigma_o == pytest.approx(0.01), "the next change")
    assert (session.config.anchor, session.config.regressor) == (before.anchor, before.regressor)


# ----------------------------------------------------------------------------- live
def test_live_session_anchors_each_pushed_frame_once(rec):
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.live import LiveSession
    from kinedepth_viz.io.recording.reader import Recording

    cfg = EstimatorConfig(anchor=True)
    frames = Recording.open(rec)
    live = LiveSession.create(frames.meta, frames[0], config=cfg, mesh_kind="collision")
    try:
        want, fits = by_hand(rec, live, cfg)
        for i in range(len(frames)):
            res = live.push(frames[i])
            np.testing.assert_allclose(res.estimate.mean, want[i], rtol=1e-9, atol=1e-12)
            assert res.anchor.status == fits[i].status
    finally:
        live.close()
