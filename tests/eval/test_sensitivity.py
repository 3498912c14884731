"""The depth model replaced in an evaluation (``eval.mde_variants``, ``run_benchmark(mde_profile=, mde_overrides=)``),
the sensitivity study (``eval.sensitivity``) and the results page's parts ``sensitivity``, ``benchmark_harsh``
and ``fit_harsh``. Tiny and deterministic: 1-2 trajectories of 3-10 frames, 1-2 methods."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from kinedepth_viz.cli.main import run
from kinedepth_viz.eval.benchmark import run_benchmark
from kinedepth_viz.eval.mde_variants import FLICKER_FIELDS, SPATIAL_BIAS_FIELD, resimulated_recording, scenario_with_mde
from kinedepth_viz.eval.recording_eval import fit_table
from kinedepth_viz.eval.schema import BenchmarkResult
from kinedepth_viz.eval.sensitivity import SensitivityConfig, SensitivityResult, keypoint_candidates
from kinedepth_viz.results import run_results
from kinedepth_viz.sim.generate import Simulation, generate
from kinedepth_viz.sim.mde_sim import MdeErrorParams, MdeParamError
from kinedepth_viz.sim.scenario import default_scenario, with_overrides

TINY = SensitivityConfig(
    trajectories=2,
    frames=10,
    methods=("affine",),
    candidates=("kf",),
    bias_amplitudes=(0.0, 0.09),
    flicker_factors=(0.0,),
)
"""4 depth models (the profile's, amplitude 0 and 9 %, no flicker) x 2 trajectories x 10 frames, 2 methods."""


def _first_frame(**overrides: float):
    scenario = scenario_with_mde(with_overrides(default_scenario(), frames=2, seed=0), None, overrides)
    return Simulation(scenario).frame(0)


def test_the_swept_fields_are_the_calibrated_profiles_effects() -> None:
    p = MdeErrorParams()
    assert (getattr(p, SPATIAL_BIAS_FIELD), tuple(getattr(p, f) for f in FLICKER_FIELDS)) == (0.01, (0.01, 0.01))
    assert "kf_disparity_prior" not in keypoint_candidates() and "kf_surface" not in keypoint_candidates()
    assert "kf" not in keypoint_candidates(("kf", "affine"))


def test_override_changes_the_depth_model_not_the_frames() -> None:
    flat, biased = _first_frame(bias_field_amp=0.0), _first_frame(bias_field_amp=0.09)
    np.testing.assert_array_equal(flat.depth_gt_m, biased.depth_gt_m)
    ok = np.isfinite(flat.depth_rel) & np.isfinite(biased.depth_rel)
    ratio = biased.depth_rel[ok] / flat.depth_rel[ok]
    assert np.std(ratio) > 0.01  # a 9 % field moves the relative depth by percents
    np.testing.assert_array_equal(_first_frame(bias_field_amp=0.0).depth_rel, flat.depth_rel)  # deterministic
    for bad, key in (({"bias_field_amp": 1.5}, "bias_field_amp"), ({"no_such": 1.0}, "no_such")):
        with pytest.raises(MdeParamError) as err:
            run_benchmark(["kf"], trajectories=1, frames=2, mde_overrides=bad)
        assert err.value.key == key
    with pytest.raises(MdeParamError, match="profile: must be one of"):
        run_benchmark(["kf"], trajectories=1, frames=2, mde_profile="soft")


def _frame_2(**overrides: float) -> np.ndarray:
    frames = iter(Simulation(scenario_with_mde(with_overrides(default_scenario(), frames=3, seed=0), None, overrides)))
    return [next(frames) for _ in range(3)][-1].depth_rel.astype(np.float64)


def test_each_sweep_changes_only_its_effect() -> None:
    """Amplitudes scale one and the same field; flicker strengths differ by one affine map of the frame."""
    r0, r3, r6 = (_frame_2(bias_field_amp=a) for a in (0.0, 0.03, 0.06))
    moved = np.abs(r3 - r0) > 1e-3
    assert moved.mean() > 0.5
    np.testing.assert_allclose((r6 - r0)[moved] / (r3 - r0)[moved], 2.0, rtol=0.02)
    f0 = _frame_2(flicker_log_scale_std=0.0, flicker_shift_std=0.0)
    f4 = _frame_2(flicker_log_scale_std=0.04, flicker_shift_std=0.04)
    A = np.stack([f0.ravel(), np.ones(f0.size)], axis=1)
    coef, *_ = np.linalg.lstsq(A, f4.ravel(), rcond=None)
    assert np.abs(A @ coef - f4.ravel()).max() < 1e-5 and abs(coef[0] - 1) > 1e-3  # affine, and not the identity


def test_every_effect_off_makes_the_oracle_exact_and_is_recorded() -> None:
    ideal = dataclasses.asdict(MdeErrorParams.ideal())
    res = run_benchmark(["affine"], trajectories=1, frames=3, mde_profile="calibrated", mde_overrides=ideal)
    assert res.methods["oracle_affine"].scene_error_m < 1e-3  # r = 2.5 / Z + 0.3 exactly: 1/Z affine in r
    assert res.methods["affine"].scene_error_m < _calibrated_affine_error()
    d = json.loads(json.dumps(res.to_json()))
    assert d["config"]["mde_profile"] == "calibrated" and d["config"]["mde_overrides"] == ideal
    assert BenchmarkResult.from_json(d).to_json() == d
    plain = run_benchmark(["affine"], trajectories=1, frames=2).to_json()["config"]
    assert "mde_profile" not in plain and "mde_overrides" not in plain  # older JSON stays as it was


def _calibrated_affine_error() -> float:
    return run_benchmark(["affine"], trajectories=1, frames=3).methods["affine"].scene_error_m


def test_sensitivity_study_json_round_trip_and_reuse(tmp_path) -> None:
    md, fig = tmp_path / "results.md", tmp_path / "results"
    out = run_results(md, fig, parts=("sensitivity",), sensitivity=TINY, progress=False)
    res = out["parts"]["sensitivity"]
    saved = json.loads((fig / "sensitivity.json").read_text())
    assert res.to_json() == saved and SensitivityResult.from_json(saved) == res
    assert res.seeds == (0, 1) and res.best_keypoints == "kf" and res.methods == ("affine", "kf", "oracle_poly2")
    bias, flicker = res.sweep("spatial_bias"), res.sweep("flicker")
    assert [p.value for p in bias.points] == [0.0, 0.01, 0.09] and [p.value for p in flicker.points] == [0.0, 1.0]
    assert bias.points[2].overrides == {"bias_field_amp": 0.09}
    assert flicker.points[0].overrides == {"flicker_log_scale_std": 0.0, "flicker_shift_std": 0.0}
    # the profile's point is shared (run once, with the candidate) and its wall time counted once
    assert bias.points[1].at_profile and flicker.points[1].at_profile
    assert bias.points[1].methods == flicker.points[1].methods
    assert bias.points[1].wall_s > 0 and flicker.points[1].wall_s == 0
    for p in (*bias.points, *flicker.points):
        s = p.methods["affine"]
        per = np.array(s.per_trajectory_scene_error_m, dtype=float)
        assert len(per) == 2 and s.scene_error_m == pytest.approx(per.mean())
        assert s.scene_error_std_m == pytest.approx(per.std())
    assert bias.points[0].methods["affine"] != bias.points[2].methods["affine"]
    text = md.read_text()
    assert "## Sensitivity study" in text and "n = 2 trajectories" in text and "`kf`" in text
    a = bias.points[2].methods["affine"]
    assert f"{100 * a.scene_error_m:.1f} ± {100 * a.scene_error_std_m:.1f}" in text
    assert (fig / "sensitivity.png").stat().st_size > 0
    # re-rendered from the saved JSON: the same page, nothing run
    again = run_results(tmp_path / "again.md", fig, parts=(), reuse=("sensitivity",), progress=False)
    assert again["parts"]["sensitivity"] == res and (tmp_path / "again.md").read_text() == text
    # ... and through the CLI (its page names the command, the section is the same)
    md3 = tmp_path / "cli.md"
    assert (
        run(
            [
                "results",
                "--parts",
                "sensitivity",
                "--reuse",
                "sensitivity",
                "--markdown",
                str(md3),
                "--figures",
                str(fig),
                "--no-progress",
                "--force",  # the figure is re-rendered over the first run's
            ]
        )
        == 0
    )
    section = text[text.index("## Sensitivity study") :]
    assert md3.read_text().endswith(section)


def test_harsh_parts_benchmark_and_refit_of_a_resimulated_recording(tmp_path) -> None:
    rec = generate(tmp_path / "rec", with_overrides(default_scenario(), frames=3), progress=False)
    same = resimulated_recording(rec, None)  # the stored depth model: the stored frames again
    harsh = resimulated_recording(rec, "harsh")
    from kinedepth_viz.io.recording.reader import Recording

    stored = Recording.open(rec)
    assert len(same) == len(harsh) == 3
    for i in range(3):
        f, g, h = stored[i], same[i], harsh[i]
        np.testing.assert_allclose(g.depth_rel, f.depth_rel, rtol=2e-3)  # float16 on disk
        np.testing.assert_allclose(h.depth_gt_m, f.depth_gt_m, atol=1e-4)
        assert not np.allclose(h.depth_rel, f.depth_rel, rtol=1e-2)
    with pytest.raises(ValueError, match="read in order"):
        harsh[2]
    assert fit_table(rec, max_frames=2, source=resimulated_recording(rec, "harsh")).frames == 2
    md, fig = tmp_path / "r.md", tmp_path / "fig"
    out = run_results(
        md,
        fig,
        parts=("benchmark", "fit", "benchmark_harsh", "fit_harsh"),
        trajectories=1,
        frames=3,
        harsh_trajectories=1,
        harsh_frames=3,
        benchmark_methods=("affine",),
        fit_data=rec,
        fit_frames=2,
        progress=False,
    )
    parts = out["parts"]
    assert parts["benchmark_harsh"].config.mde_profile == "harsh" and parts["benchmark"].config.mde_profile is None
    assert parts["fit_harsh"].mde_profile == "harsh" and parts["fit"].mde_profile is None
    assert parts["fit_harsh"].families["poly2"] != parts["fit"].families["poly2"]
    text = md.read_text()
    assert "### Table I, both profiles" in text and "### Curve-fit table, both profiles" in text
    assert "kinedepth-viz benchmark --profile harsh --trajectories 1 --frames 3" in text
    again = run_results(
        tmp_path / "again.md", fig, parts=(), reuse=("benchmark", "fit", "benchmark_harsh", "fit_harsh"), progress=False
    )
    assert again["parts"] == parts and (tmp_path / "again.md").read_text() == text


def test_a_recording_its_scenario_does_not_reproduce_is_refused_before_anything_runs(tmp_path) -> None:
    rec = generate(tmp_path / "rec", with_overrides(default_scenario(), frames=2, seed=3), progress=False)
    with pytest.raises(ValueError, match="does not reproduce its joint angles"):  # the stored text says seed 0
        run_results(tmp_path / "r.md", tmp_path / "fig", parts=("benchmark", "fit_harsh"), fit_data=rec, progress=False)
    assert not (tmp_path / "fig" / "benchmark.json").exists()
