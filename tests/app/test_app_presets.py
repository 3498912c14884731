"""Every preset of the registry runs in the app: its fixed options reach the estimator, its source is observed,
and the regressor list offers exactly the families it runs with."""

from __future__ import annotations

import numpy as np
import pytest

from kinedepth_viz.app.config import (
    METHODS,
    REGRESSOR_FAMILIES,
    EstimatorConfig,
    build_estimator,
    fixed_controls,
    supported_regressors,
)
from kinedepth_viz.core.estimators.anchored import AnchoredEstimator
from kinedepth_viz.core.regressors.registry import get_regressor
from kinedepth_viz.presets import METHODS as PRESETS


def test_every_preset_is_offered():
    """All but the benchmark-only ``*_fused`` ones (app.config.METHODS)."""
    assert set(METHODS) == {name for name, spec in PRESETS.items() if spec.fusion is None}
    assert len(METHODS) < len(PRESETS)


@pytest.mark.parametrize("name", list(METHODS))
def test_preset_options_reach_the_estimator(name):
    spec = PRESETS[name]
    cfg = EstimatorConfig(method=name).clamped()
    est = build_estimator(cfg)
    assert isinstance(est, AnchoredEstimator) == spec.anchored
    inner = getattr(est, "inner", est)
    for k, v in spec.options:
        got = getattr(inner.config, k)
        assert got == v or np.allclose(got, v), (k, got, v)
    assert cfg.observations == (spec.observation if spec.observation != "keypoints" else "keypoints")
    assert cfg.anchor == spec.anchored or not spec.anchored
    # a control the preset fixes changes nothing: Σt dragged on kf_slow stays 1e-5
    if "sigma_t" in dict(spec.options):
        assert "sigma_t" in fixed_controls(name)
        moved = build_estimator(cfg.replace(sigma_t=1.0))
        assert getattr(moved, "inner", moved).config.sigma_t == dict(spec.options)["sigma_t"]


def test_regressor_list_is_what_the_method_accepts():
    # the Kalman filters: exactly the families linear in β (a second source of truth: the family's own flag)
    linear = tuple(f for f in REGRESSOR_FAMILIES if get_regressor(f).is_linear)
    assert supported_regressors("kf") == linear == supported_regressors("hybrid")
    assert supported_regressors("lsq") == REGRESSOR_FAMILIES
    assert supported_regressors("kf_disparity") == ("inverse_affine",)
    assert supported_regressors("affine") == ("inverse_affine",)
    for fam in set(REGRESSOR_FAMILIES) - set(linear):
        with pytest.raises(ValueError):
            build_estimator(EstimatorConfig(method="kf", regressor=fam))


@pytest.fixture(scope="module")
def sim_session(tmp_path_factory):
    """Three frames of the demo recording (a simulator scenario: its table is the support plane)."""
    from support import DEMO

    from kinedepth_viz.app.session import ReplaySession
    from kinedepth_viz.io.recording.reader import Recording
    from kinedepth_viz.io.recording.writer import RecordingWriter
    from kinedepth_viz.sim.scenario import recording_support_plane

    src = Recording.open(DEMO)
    out = tmp_path_factory.mktemp("presets") / "demo3"
    with RecordingWriter(out, src.meta) as w:
        for i in range(3):
            w.append(src[i])
    plane = recording_support_plane(src.meta.scenario_toml)
    s = ReplaySession.open(out, support_plane=plane, mesh_kind="collision")
    yield s
    s.close()


@pytest.mark.parametrize("name", [n for n in METHODS if n not in ("lstm", "hybrid", "hybrid_anchored")])
def test_every_preset_steps_in_the_session(sim_session, name):
    from kinedepth_viz.app.config import DisplayConfig

    s = sim_session
    s.set_config(EstimatorConfig(method=name))
    assert s.config.method == name
    for i in range(2):
        res = s.result(i, DisplayConfig(max_points=2_000))
    assert res.estimate is not None and np.all(np.isfinite(res.estimate.mean))
    obs = s.estimator_obs(1)
    src = PRESETS[name].observation
    m = len(s.spec)
    if src == "keypoints":
        assert len(obs.depth_m) == m
    elif src == "keypoints+plane":
        assert len(obs.depth_m) > m
    else:  # plane or surface only: many pixels, none of them a keypoint's
        assert len(obs.depth_m) > m and np.isfinite(obs.depth_m).all()
        kp = s.cached(1).obs.uv_px
        assert not np.isin(obs.uv_px.view(complex), kp.view(complex)).any()


def test_gui_offers_the_families_and_disables_fixed_controls(tiny_plane_recording):
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    app = App(ReplaySession.open(tiny_plane_recording), port=0, robot_meshes="collision")
    try:
        c = app.controls
        assert tuple(c.method.options) == METHODS
        assert tuple(c.regressor.options) == supported_regressors("kf")
        c.method.value = "kf_disparity_slow"  # as the browser would (callbacks run in this thread)
        assert app.state.config.method == "kf_disparity_slow"
        assert tuple(c.regressor.options) == ("inverse_affine",)
        assert app.state.config.regressor == "inverse_affine"
        assert c.sigma_t.disabled and not c.sigma_o.disabled and c.tau.disabled
        assert "sigma_t = 1e-05" in c.preset_info.content
        c.method.value = "kf_anchored"
        assert app.state.config.anchor and c.anchor.disabled
    finally:
        app.stop()
