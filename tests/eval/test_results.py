"""Tests of the results page: the pick-and-place section from a known result, and one tiny real run of
``run_results`` whose page must quote the numbers of the JSON it saved and re-render identically from it."""

from __future__ import annotations

import json

import pytest

from kinedepth_viz.cli.main import run
from kinedepth_viz.eval.intervals import wilson_interval
from kinedepth_viz.eval.schema import BenchmarkResult
from kinedepth_viz.eval.schema_recording import FitTable
from kinedepth_viz.pickplace.config import TaskConfig
from kinedepth_viz.pickplace.report import best_by_variant, markdown_pickplace
from kinedepth_viz.pickplace.schema import PickPlaceMethod, PickPlaceResult, TrialResult
from kinedepth_viz.results import run_results, write_results_page


def _trial(success: bool, reason: str, config: str) -> TrialResult:
    return TrialResult(
        trial=0,
        config=config,
        success=success,
        grasp=success or reason == "outside_opening",
        place=success,
        reason=reason,
        steps=0,
        wall_s=0.0,
    )


def _method(per: list[TrialResult]) -> PickPlaceMethod:
    """A method row as ``run_pick_place`` makes it, its rates computed here from ``per``."""
    n = len(per)
    by = {
        c: sum(r.success for r in per if r.config == c) / max(1, sum(r.config == c for r in per))
        for c in ("easy", "intermediate", "hard")
    }
    grasps = [r for r in per if r.grasp]
    return PickPlaceMethod(
        success_rate=sum(r.success for r in per) / n,
        by_config=by,
        trials=n,
        grasp_rate=len(grasps) / n,
        place_rate_given_grasp=sum(r.success for r in grasps) / len(grasps) if grasps else None,
        median_grasp_lateral_error_mm=1.5,
        median_release_error_mm=None,
        per_trial=tuple(per),
    )


@pytest.fixture
def pick_result() -> PickPlaceResult:
    cfgs = ["easy", "intermediate", "hard"] * 3 + ["easy"]
    ok = [_trial(True, "ok", c) for c in cfgs]
    # kf: 9 of 10 (one yaw failure on the 'hard' trial 2) -> exactly at the 90 % target
    kf = list(ok)
    kf[2] = _trial(False, "yaw", "hard")
    # affine: 7 of 10 (two lateral, one outside the opening)
    aff = list(ok)
    aff[0], aff[1], aff[4] = (
        _trial(False, "lateral", "easy"),
        _trial(False, "lateral", "intermediate"),
        _trial(False, "outside_opening", "intermediate"),
    )
    lsq = [_trial(False, "vertical", c) for c in cfgs]
    methods = {
        "kf": _method(lsq),
        "oracle": _method(ok),
        "kf+tablecup": _method(kf),
        "affine+tablecup": _method(aff),
        "oracle+tablecup": _method(ok),
    }
    return PickPlaceResult(methods, trials=10, seed=3, placements=(), task=TaskConfig(), wall_s=12.0)


def test_pickplace_section_counts_and_target(pick_result: PickPlaceResult) -> None:
    text = markdown_pickplace(pick_result, command="kinedepth-viz pick-place ...")
    assert best_by_variant(pick_result) == {"": ("kf", 0.0), "tablecup": ("kf+tablecup", 0.9)}
    rows = {line.split("|")[1].strip(): line for line in text.splitlines() if line.startswith("| `")}
    assert set(rows) == {"`kf`", "`oracle`", "`kf+tablecup`", "`affine+tablecup`", "`oracle+tablecup`"}
    cells = [c.strip() for c in rows["`affine+tablecup`"].split("|")[1:-1]]
    # success, easy, intermediate, hard (each with its Wilson 95 % interval), grasp
    ci = {
        k: "({:.0f}–{:.0f})".format(*(100 * x for x in wilson_interval(*k))) for k in ((7, 10), (3, 4), (1, 3), (3, 3))
    }
    assert cells[1:6] == [f"**70 %** {ci[7, 10]}", f"75 % {ci[3, 4]}", f"33 % {ci[1, 3]}", f"100 % {ci[3, 3]}", "80 %"]
    assert cells[-1] == "lateral 2, outside_opening 1"
    assert "yaw 1" in rows["`kf+tablecup`"]
    assert "vertical 10" in rows["`kf`"]
    # the two variants are separate tables, the paper loop's first (its order in the result)
    assert text.index("paper loop (Cartesian)") < text.index("`kf`") < text.index("image-space grasp and place")
    lo, hi = (100 * x for x in wilson_interval(9, 10))
    assert (
        f"- ablation `+tablecup`: best `kf+tablecup` **90 %** (95 % interval {lo:.0f}–{hi:.0f} %); "
        "per-frame baselines `affine+tablecup` 70 %"
    ) in text  # an ablation is never judged against the target
    assert "- paper loop: best `kf` **0 %** (95 % interval 0–28 %) -> not met" in text
    assert "One trial is worth 10 %" in text


def test_results_page_small_real_run(tmp_path) -> None:
    md, fig = tmp_path / "results.md", tmp_path / "results"
    out = run_results(
        md,
        fig,
        trajectories=1,
        frames=3,
        trials=1,
        workers=1,
        fit_frames=2,
        benchmark_methods=("kf", "affine"),
        pickplace_methods=("oracle",),
        progress=False,
        parts=("benchmark", "fit", "pickplace"),
    )
    assert out["markdown"] == md
    saved = {
        p: json.loads((fig / name).read_text())
        for p, name in (("benchmark", "benchmark.json"), ("fit", "fit_table.json"), ("pickplace", "pickplace.json"))
    }
    assert {p: r.to_json() for p, r in out["parts"].items()} == saved
    assert saved["fit"]["max_frames"] == 2 and saved["pickplace"]["workers"] == 1
    assert isinstance(out["parts"]["benchmark"], BenchmarkResult) and isinstance(out["parts"]["fit"], FitTable)
    text = md.read_text()
    for heading in ("## Summary", "## Table I", "## Curve-fit table", "## Table II"):
        assert heading in text
    # the page quotes the saved numbers
    kf = saved["benchmark"]["methods"]["kf"]
    assert f"**{100 * kf['scene_error_m']:.1f} ± {100 * kf['scene_error_std_m']:.1f}**" in text
    poly2 = saved["fit"]["families"]["poly2"]
    assert f"| `poly2` | yes | {poly2['fit_percent']:.1f} | {poly2['fit_percent_per_frame']:.1f} |" in text
    oracle = saved["pickplace"]["methods"]["oracle"]
    assert f"| `oracle` | **{100 * oracle['success_rate']:.0f} %** (" in text
    assert (fig / "scene_error_over_time.png").stat().st_size > 0
    # every part re-rendered from its JSON gives the same page, without running anything
    md2 = tmp_path / "again.md"
    again = run_results(md2, fig, reuse=("benchmark", "fit", "pickplace"), progress=False, parts=())
    assert again["parts"] == out["parts"]
    assert md2.read_text() == text
    # the stand-alone commands quoted are those of the saved configs
    assert "kinedepth-viz pick-place --trials 1 --seed 0 --workers 1 --method oracle" in text
    assert "kinedepth-viz benchmark --trajectories 1 --frames 3" in text


def test_results_reuse_errors_and_cli(tmp_path, pick_result: PickPlaceResult) -> None:
    (tmp_path / "fig").mkdir()
    (tmp_path / "fig" / "fit_table.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match=r"benchmark\.json, .*pickplace\.json; run those"):
        run_results(tmp_path / "r.md", tmp_path / "fig", reuse=("benchmark", "fit", "pickplace"), progress=False)
    with pytest.raises(ValueError, match="unknown part"):
        run_results(tmp_path / "r.md", tmp_path / "fig", reuse=("tables",), progress=False)
    assert run(["results", "--trials", "0", "--markdown", str(tmp_path / "r.md")]) == 2
    # a page from one part only
    page = write_results_page({"pickplace": pick_result}, tmp_path / "only.md", tmp_path)
    text = page.read_text()
    assert "## Table II" in text and "## Table I:" not in text
    assert "- Table II, paper loop: best `kf` **0 %** (95 % interval 0–28 %) -> not met" in text
    assert "- Table II, ablation `+tablecup`: best `kf+tablecup` **90 %**" in text


def test_figure_methods_and_targets_separate_extra_assumptions() -> None:
    """The best method overall and the best one with only the paper's knowledge are both named."""
    from kinedepth_viz.eval.metrics import TaskRegion
    from kinedepth_viz.eval.report import figure_methods, target_lines
    from kinedepth_viz.eval.schema import BenchmarkConfig, BenchmarkMethod, Machine, Traces

    def bench_result(errors: dict[str, float]) -> BenchmarkResult:
        methods = {
            m: BenchmarkMethod("", m.startswith("oracle"), e, 0.0, (), (), 1.0, 1.0, (e,)) for m, e in errors.items()
        }
        return BenchmarkResult(
            BenchmarkConfig(1, 0, 2, 8, 6, 256, 1, TaskRegion()),
            Machine(2, "x", "3", "x"),
            1.0,
            (),
            (0,),
            methods,
            Traces({}, 0, (), {}),
            None,
        )

    res = bench_result(
        {
            "kf": 0.20,
            "lstm": 0.19,
            "affine": 0.15,
            "kf_disparity_slow": 0.115,
            "kf_disparity_kp_plane": 0.079,
            "lsq": 0.9,
            "oracle_poly2": 0.077,
        }
    )
    assert figure_methods(res) == ["kf", "lstm", "affine", "kf_disparity_kp_plane", "kf_disparity_slow", "oracle_poly2"]
    text = "\n".join(target_lines(res))
    assert "Best estimator: `kf_disparity_kp_plane` (assumes the known table plane), scene error 7.9 cm." in text
    assert "what the paper's method knows: `kf_disparity_slow`, scene error 11.5 cm." in text
    assert "ratio **1.49** -> not met" in text and "ratio **1.03** -> met" in text
