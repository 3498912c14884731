"""Tests of the app's "Auto-tune Σ" (``app.autotune``): the background study, its cancel, the panel's Apply.

The observations it tunes on are checked against ``tune.data.load_recording`` (the CLI's path to the
same recording), its best value against ``tune.objective.score_recording`` of the best setting.
"""

from __future__ import annotations

import numpy as np
import pytest

from kinedepth_viz.app.autotune import AutoTune, session_recording
from kinedepth_viz.app.config import EstimatorConfig
from kinedepth_viz.presets import METHODS
from kinedepth_viz.tune.data import load_recording
from kinedepth_viz.tune.objective import make_tuned, score_recording
from kinedepth_viz.tune.study import RANGES


@pytest.fixture(scope="module")
def session(tiny_sim_recording):
    from kinedepth_viz.app.session import ReplaySession

    s = ReplaySession.open(str(tiny_sim_recording))
    yield s
    s.close()


def test_observations_are_those_of_the_cli(session, tiny_sim_recording) -> None:
    app_rec = session_recording(session)
    cli_rec = load_recording(tiny_sim_recording)
    np.testing.assert_array_equal(app_rec.visible, cli_rec.visible)
    v = cli_rec.valid()
    np.testing.assert_allclose(app_rec.rel[v], cli_rec.rel[v], rtol=1e-12)
    np.testing.assert_allclose(app_rec.depth_m[v], cli_rec.depth_m[v], rtol=1e-12)
    assert not app_rec.has_gt  # self-supervised: the app never scores against GT


def test_autotune_finds_a_setting_and_reports_it(session) -> None:
    seen = []
    tuner = AutoTune(session, on_change=seen.append)
    tuner.start(EstimatorConfig(method="kf"), trials=6, seed=2)
    s = tuner.wait(120)
    assert s.state == "done" and s.done == 6 and s.total == 6, s
    assert all(RANGES[k][0] <= s.best[k] <= RANGES[k][1] for k in ("sigma0", "sigma_t", "sigma_o"))
    rec = session_recording(session)
    best = make_tuned(METHODS["kf"], s.best)
    assert s.best["value"] == pytest.approx(score_recording(rec, best).heldout_m, rel=1e-9)
    assert s.current_value == pytest.approx(score_recording(rec, METHODS["kf"]).heldout_m, rel=1e-12)
    assert s.best["value"] <= s.current_value or s.done < 6  # the paper's setting is one the study could beat
    assert [x.state for x in seen][0] == "observing" and "running" in [x.state for x in seen]


def test_cancel_and_bad_method(session) -> None:
    tuner = AutoTune(session)
    tuner.start(EstimatorConfig(method="kf_disparity"), trials=200)
    tuner.cancel()
    s = tuner.status
    assert s.state in ("cancelled", "failed") and (s.state == "cancelled" or "cancelled" in s.message)
    with pytest.raises(ValueError, match="Kalman filters"):
        tuner.start(EstimatorConfig(method="lstm"))
    with pytest.raises(ValueError, match="without anchoring"):
        tuner.start(EstimatorConfig(method="kf", anchor=True))


def test_panel_apply_moves_the_sliders(session) -> None:
    from kinedepth_viz.app.server import App

    app = App(session, port=0)
    try:
        panel = app.controls.autotune
        panel.trials.value = 5.0
        panel._start()
        s = panel.tuner.wait(120)
        assert s.state == "done" and not panel.apply.disabled
        panel._apply()
        cfg = app.state.config
        for k in ("sigma0", "sigma_t", "sigma_o"):
            assert getattr(cfg, k) == pytest.approx(s.best[k], rel=1e-9)
    finally:
        app.stop()
