"""Tests of the Σ study (``tune.study``), ``kinedepth-viz tune`` and the method file it writes.

Library-level studies run on synthetic keypoint recordings (no rendering: fast): seeded, resumable
(a study continued to N trials equals one run to N), pruned recording by recording. The CLI runs on
two tiny simulated recordings: the JSON, the best config that ``eval --config`` and ``benchmark
--config`` load, and the one-line errors.
"""

from __future__ import annotations

import json
import sys

import pytest
from support import synthetic_tune_recording as synthetic

from kinedepth_viz.cli.main import run as cli_run
from kinedepth_viz.cli.serve import app_config
from kinedepth_viz.eval.parallel import open_pool
from kinedepth_viz.eval.recording_eval import evaluate_recording
from kinedepth_viz.presets import METHODS
from kinedepth_viz.tune.method_file import load_method_file
from kinedepth_viz.tune.objective import make_tuned, score_recording
from kinedepth_viz.tune.study import RANGES, open_storage, optuna_module, run_study

RECS = [synthetic(s, frames=10) for s in (11, 12, 13)]


def _params(res) -> list[dict]:
    return [t["params"] for t in res.trials]


def test_study_is_seeded_resumes_and_prunes(tmp_path) -> None:
    once = run_study(RECS, "kf", trials=12, seed=4, storage=tmp_path / "once.journal")
    run_study(RECS, "kf", trials=5, seed=4, storage=tmp_path / "twice.journal")
    twice = run_study(RECS, "kf", trials=12, seed=4, storage=tmp_path / "twice.journal")
    assert _params(twice) == _params(once) and len(once.trials) == 12
    other = run_study(RECS, "kf", trials=12, seed=5, storage=tmp_path / "other.journal")
    assert _params(other) != _params(once)
    for t in once.trials:  # log-uniform inside the ranges
        assert all(RANGES[k][0] <= v <= RANGES[k][1] for k, v in t["params"].items())
    states = [t["state"] for t in once.trials]
    assert "pruned" in states and states.count("complete") >= 5
    pruned = [t for t in once.trials if t["state"] == "pruned"]
    assert all(len(t["recordings"]) < len(RECS) for t in pruned)
    # the best is the complete trial of least mean held-out error, and that value is the scores' mean
    complete = [t for t in once.trials if t["state"] == "complete"]
    best = min(complete, key=lambda t: t["value"])
    assert once.best["trial"] == best["number"]
    spec = make_tuned(METHODS["kf"], best["params"])
    mean = sum(score_recording(r, spec).heldout_m for r in RECS) / len(RECS)
    assert once.best["value"] == pytest.approx(mean, rel=1e-12)
    assert once.best["trial_params"] == best["params"] and once.best["method"] == "kf"


def test_best_setting_is_scaled_to_a_calibrated_nis(tmp_path) -> None:
    res = run_study(RECS, "kf", trials=6, seed=3, storage=tmp_path / "s.journal")
    b, raw = res.best, res.best["trial_params"]
    c = b["nis_scale"]
    assert c > 0 and all(b[k] == pytest.approx(c * raw[k], rel=1e-12) for k in raw)
    scaled = [score_recording(r, make_tuned(METHODS["kf"], b)) for r in RECS]
    trial = [score_recording(r, make_tuned(METHODS["kf"], raw)) for r in RECS]
    # the same predictions (the KF mean depends on the ratios of the Σ only), NIS/n now 1 on average
    for s, t in zip(scaled, trial):
        assert s.heldout_m == pytest.approx(t.heldout_m, rel=1e-9)
        assert s.nis_per_dof == pytest.approx(t.nis_per_dof / c, rel=1e-9)
    assert sum(s.nis_per_dof for s in scaled) / len(scaled) == pytest.approx(1.0, rel=1e-9)
    assert [s.to_json() for s in scaled] == b["recordings"]
    # a relative noise model ignores Σo: no common scale to calibrate, the trial's own setting is kept
    gated = run_study(RECS, "kf_disparity_gated", trials=3, seed=3, storage=tmp_path / "g.journal")
    assert gated.best["nis_scale"] is None and "trial_params" not in gated.best


def test_killed_study_resumes(tmp_path) -> None:
    path = tmp_path / "s.journal"
    run_study(RECS, "kf", trials=3, seed=0, storage=path)
    optuna = optuna_module()
    study = optuna.load_study(study_name="kinedepth-tune:kf:heldout", storage=open_storage(path))
    study.ask()  # a trial left RUNNING, as a kill leaves it
    res = run_study(RECS, "kf", trials=6, seed=0, storage=path)
    states = [t["state"] for t in res.trials]
    assert states.count("fail") == 1 and len(states) - 1 == 6


def test_study_on_a_process_pool_is_deterministic_and_scores_alike(tmp_path) -> None:
    with open_pool("process", workers=2) as pool:
        par = run_study(RECS, "kf", trials=6, seed=1, storage=tmp_path / "b", pool=pool)
        again = run_study(RECS, "kf", trials=6, seed=1, storage=tmp_path / "c", pool=pool)
    # batches of 2 change what the sampler has seen when it draws: another study than workers=1, but a fixed one
    assert _params(par) == _params(again) and len(par.trials) == 6
    for t in par.trials:  # what the workers computed is what this process computes
        spec = make_tuned(METHODS["kf"], t["params"])
        assert t["recordings"] == [score_recording(r, spec).to_json() for r in RECS[: len(t["recordings"])]]


def test_study_bad_input(tmp_path) -> None:
    with pytest.raises(ValueError, match="trials must be >= 1"):
        run_study(RECS, "kf", trials=0, storage=tmp_path / "x")
    with pytest.raises(ValueError, match="no ground-truth depth, needed by --objective gt"):
        run_study(RECS, "kf", trials=1, objective="gt", storage=tmp_path / "x")
    run_study(RECS, "kf", trials=1, storage=tmp_path / "kf.journal")
    with pytest.raises(ValueError, match=r"holds another study \(kinedepth-tune:kf:heldout\)"):
        run_study(RECS, "kf_disparity", trials=1, storage=tmp_path / "kf.journal")
    with pytest.raises(ValueError, match="was run with recordings"):
        run_study(RECS[:2], "kf", trials=2, storage=tmp_path / "kf.journal")


# ----------------------------------------------------------------------------- the CLI
@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[str]:
    from kinedepth_viz.sim.generate import generate
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    root = tmp_path_factory.mktemp("tune_recs")
    out = []
    for s in (3, 4):
        sc = with_overrides(default_scenario(), frames=5, seed=s, width=96, height=72)
        out.append(str(generate(root / f"rec{s}", sc, progress=False)))
    return out


def _tune(recordings, tmp_path, *extra) -> tuple[int, list[str]]:
    argv = ["tune", "--data", *recordings, "--method", "kf", "--json", str(tmp_path / "t.json")]
    return cli_run([*argv, "--best-config", str(tmp_path / "best.toml"), "--no-progress", *extra])


def test_cli_tune_continues_and_writes_a_loadable_config(recordings, tmp_path, capsys) -> None:
    assert _tune(recordings, tmp_path, "--trials", "3") == 0
    first = json.loads((tmp_path / "t.json").read_text())
    assert _tune(recordings, tmp_path, "--trials", "5", "--force") == 0
    doc = json.loads((tmp_path / "t.json").read_text())
    assert [t["params"] for t in doc["trials"][:3]] == [t["params"] for t in first["trials"]]
    assert len(doc["trials"]) == 5 and doc["storage"] == f"{tmp_path / 't.json'}.journal"
    best = doc["best"]
    assert set(best) >= {"method", "sigma0", "sigma_t", "sigma_o", "value", "trial"}
    name, spec = load_method_file(tmp_path / "best.toml")
    assert name == "kf_tuned" and spec.estimator == "kf"
    assert dict(spec.options) == {k: best[k] for k in ("sigma0", "sigma_t", "sigma_o")}
    # eval --config runs exactly that setting: the same numbers as the library with the tuned spec
    out = tmp_path / "e.json"
    code = cli_run(["eval", "--data", recordings[0], "--config", str(tmp_path / "best.toml"), "--json", str(out)])
    assert code == 0
    ev = json.loads(out.read_text())
    ref = evaluate_recording(recordings[0], ["kf_tuned"], extra_methods={"kf_tuned": make_tuned(METHODS["kf"], best)})
    assert ev["methods"]["kf_tuned"]["scene_error_m"] == ref.methods["kf_tuned"].scene_error_m
    assert ev["methods"]["kf_tuned"]["final_beta"] == list(ref.methods["kf_tuned"].final_beta)
    # benchmark --config beside a preset
    code = cli_run(
        ["benchmark", "--config", str(tmp_path / "best.toml"), "--method", "kf", "--trajectories", "1"]
        + ["--frames", "2", "--width", "96", "--height", "72", "--out", str(tmp_path / "b"), "--no-progress"]
    )
    assert code == 0
    bench = json.loads((tmp_path / "b" / "benchmark.json").read_text())
    assert {"kf", "kf_tuned"} <= set(bench["methods"])
    assert bench["methods"]["kf_tuned"]["scene_error_m"] != bench["methods"]["kf"]["scene_error_m"]
    # serve --config: the app's starting estimator
    cfg = app_config(str(tmp_path / "best.toml"), spec)
    assert (cfg.method, cfg.sigma0, cfg.sigma_t, cfg.sigma_o) == (
        "kf",
        best["sigma0"],
        best["sigma_t"],
        best["sigma_o"],
    )
    capsys.readouterr()


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_cli_bad_input(recordings, tmp_path, capsys, monkeypatch) -> None:
    assert _tune(recordings, tmp_path, "--trials", "0") == 2
    assert _one_line(capsys) == "kinedepth-viz: error: --trials: must be > 0"
    assert _tune(recordings, tmp_path, "--trials", "1", "--method", "lstm") == 2
    assert _one_line(capsys).startswith(
        "kinedepth-viz: error: --method: unknown method 'lstm'; valid: kf, kf_disparity"
    )
    assert _tune(recordings, tmp_path, "--trials", "1", "--storage", str(tmp_path / "s")) == 0
    capsys.readouterr()
    code = cli_run(
        ["tune", "--data", *recordings, "--method", "kf_disparity", "--trials", "1", "--storage", str(tmp_path / "s")]
        + ["--json", str(tmp_path / "u.json"), "--best-config", str(tmp_path / "u.toml"), "--no-progress"]
    )
    assert code == 1 and "holds another study (kinedepth-tune:kf:heldout)" in _one_line(capsys)
    bad = tmp_path / "bad.toml"
    bad.write_text('[method]\npreset = "kf"\n[method.options]\nsigma_t = -1.0\n')
    assert cli_run(["eval", "--data", recordings[0], "--config", str(bad), "--json", str(tmp_path / "e.json")]) == 2
    assert _one_line(capsys).startswith(f"kinedepth-viz: error: --config {bad}: sigma_t")
    monkeypatch.setitem(sys.modules, "optuna", None)
    assert _tune(recordings, tmp_path, "--trials", "1", "--force") == 1
    assert _one_line(capsys).endswith("needs the 'tune' extra: pip install 'kinedepth-viz[tune]'")
