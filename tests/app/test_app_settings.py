"""Settings files (``app.settings``): a round trip restores every choice, bad files are one-line errors, and
``serve --settings`` / "Save settings" use them."""

from __future__ import annotations

import json

import pytest

from kinedepth_viz.app.config import DisplayConfig, EstimatorConfig
from kinedepth_viz.app.settings import SettingsError, from_json, load, to_json


def test_round_trip_restores_every_choice():
    cfg = EstimatorConfig(method="kf_disparity_slow", regressor="inverse_affine", sigma_o=0.01, tau=7)
    disp = DisplayConfig(
        colormap="inferno",
        depth_auto=False,
        depth_min_m=0.4,
        depth_max_m=1.7,
        pick_mode="ruler",
        color_mode="depth",
        point_size=0.01,
        picks=((3, 4),),
    )
    c2, d2 = from_json(to_json(cfg, disp), has_gt=True)
    assert c2 == cfg.clamped()
    assert d2 == DisplayConfig(**{**disp.__dict__, "picks": ()}).clamped(has_gt=True)


def test_values_are_clamped_and_the_regressor_fitted():
    text = json.dumps(
        {
            "estimator": {"method": "kf", "regressor": "gaussian", "sigma_o": -5},
            "display": {"colormap": "jet", "point_size": 1e9},
        }
    )
    c, d = from_json(text, has_gt=False)
    assert c.regressor == "poly2" and c.sigma_o > 0  # kf cannot run gaussian: its first family
    assert d.colormap == "turbo" and d.point_size == 0.1


@pytest.mark.parametrize(
    "text, msg",
    [
        ("{not json", "not JSON"),
        ("[1]", "JSON object"),
        ('{"display": {"bogus": 1}}', "unknown display setting bogus"),
        ('{"estimator": 3}', "'estimator' must be an object"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, text, msg):
    p = tmp_path / "s.json"
    p.write_text(text)
    with pytest.raises(SettingsError, match=msg) as e:
        load(p, has_gt=True)
    assert "\n" not in str(e.value)


def test_serve_with_a_bad_settings_file_fails_in_one_line(tmp_path, tiny_plane_recording, capsys):
    from kinedepth_viz.cli.main import run

    p = tmp_path / "s.json"
    p.write_text('{"display": {"bogus": 1}}')
    code = run(["serve", "--data", str(tiny_plane_recording), "--port", "0", "--settings", str(p)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "unknown display setting bogus" in err[0], err
    inside = tiny_plane_recording / "s.json"  # never write into the recording
    code = run(["serve", "--data", str(tiny_plane_recording), "--port", "0", "--settings", str(inside)])
    assert code != 0 and not inside.exists()


def test_save_settings_writes_what_a_new_app_starts_from(tmp_path, tiny_plane_recording):
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    p = tmp_path / "s.json"
    app = App(ReplaySession.open(tiny_plane_recording), port=0, robot_meshes="collision", settings_path=p)
    try:
        assert app.controls.save_settings.visible
        app.controls.colormap.value = "viridis"  # as the browser would
        app.controls.method.value = "kf_slow"
        assert app.save_settings() == p
    finally:
        app.stop()
    cfg, disp = load(p, has_gt=True)
    assert cfg.method == "kf_slow" and disp.colormap == "viridis"
