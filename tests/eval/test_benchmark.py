"""Tests of the multi-trajectory benchmark, its report and the robot-surface observation source.

Small runs (2 trajectories, a few frames, tiny images) check shapes, files and determinism; the
aggregation is checked against numpy on the per-frame arrays of ``run_trajectory``; the surface
sampler's depths against an independent ray cast (trimesh's own intersector on the posed meshes).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from kinedepth_viz.cli.main import run as cli_run
from kinedepth_viz.eval.benchmark import run_benchmark, run_trajectory
from kinedepth_viz.eval.metrics import TaskRegion
from kinedepth_viz.eval.report import best_method, markdown_report, write_report
from kinedepth_viz.eval.schema import BenchmarkConfig, BenchmarkMethod, BenchmarkResult, Machine, Traces
from kinedepth_viz.observe.keypoints import RobotSurfaceSampler
from kinedepth_viz.presets import METHODS
from kinedepth_viz.robot.model import RobotModel
from kinedepth_viz.sim.scenario import default_scenario

SMALL = dict(frames=4, width=96, height=72)
METHODS_SMALL = ["kf", "lstm", "hybrid", "affine", "kf_disparity_slow", "kf_disparity_surface"]


def _nanmean0(x: np.ndarray) -> np.ndarray:
    """Column means over the finite entries; NaN for a column without any (no warning)."""
    ok = np.isfinite(x)
    n = ok.sum(axis=0)
    return np.where(n > 0, np.where(ok, x, 0.0).sum(axis=0) / np.maximum(n, 1), np.nan)


@pytest.fixture(scope="module")
def small_result() -> BenchmarkResult:
    return run_benchmark(METHODS_SMALL, trajectories=2, seed=3, workers=1, **SMALL)


def test_result_shape(small_result: BenchmarkResult) -> None:
    res = small_result.to_json()
    assert BenchmarkResult.from_json(res).to_json() == res  # the round trip of a saved benchmark.json
    assert BenchmarkResult.from_json(res) == small_result
    assert small_result.seeds == (3, 4) and small_result.config.region == TaskRegion()
    names = METHODS_SMALL + ["oracle_poly2", "oracle_affine"]
    assert list(res["methods"]) == names
    M = len(res["keypoint_names"])
    assert M == 7 and res["keypoint_names"][-1] == "hand"
    assert res["seeds"] == [3, 4]
    for m in names:
        v = res["methods"][m]
        assert len(v["keypoint_error_m"]) == M and len(v["keypoint_error_std_m"]) == M
        assert len(v["per_trajectory_scene_error_m"]) == 2
        assert v["scene_error_m"] is not None and v["scene_error_m"] > 0
        assert len(res["traces"]["scene_error_m"][m]) == SMALL["frames"]
        assert len(res["traces"]["keypoint_pred_m"][m]) == SMALL["frames"]
    assert set(res["correlation"]["betas"]) == set(names)
    json.dumps(res, allow_nan=False)  # strict JSON


def test_aggregation_matches_numpy_on_per_frame_arrays(small_result: BenchmarkResult) -> None:
    per = [run_trajectory(s, METHODS_SMALL, **SMALL).scores for s in (3, 4)]
    for m in ("kf", "oracle_poly2"):
        traj_means = np.array([np.nanmean(p.methods[m].scene_error_m) for p in per])
        v = small_result.methods[m]
        np.testing.assert_allclose(v.per_trajectory_scene_error_m, traj_means, rtol=1e-12)
        np.testing.assert_allclose(v.scene_error_m, traj_means.mean(), rtol=1e-12)
        np.testing.assert_allclose(v.scene_error_std_m, traj_means.std(), rtol=1e-12)
        kp = np.array([_nanmean0(p.methods[m].keypoint_error_m) for p in per])
        with np.errstate(invalid="ignore"):
            want = np.where(np.isfinite(kp).all(axis=0), kp.mean(axis=0), np.nan)
        got = np.array([np.nan if x is None else x for x in v.keypoint_error_m])
        both = np.isfinite(want)
        np.testing.assert_allclose(got[both], want[both], rtol=1e-12)
        # keypoint error = |pred - GT| at the keypoint pixel, recomputed from the stored samples
        p = per[0]
        np.testing.assert_allclose(
            np.abs(p.methods[m].keypoint_pred_m - p.keypoint_gt_m),
            p.methods[m].keypoint_error_m,
            equal_nan=True,
            rtol=1e-12,
        )


def test_deterministic_and_independent_of_workers(small_result: BenchmarkResult) -> None:
    again = run_benchmark(METHODS_SMALL, trajectories=2, seed=3, workers=2, **SMALL)
    for m, v in small_result.methods.items():
        assert again.methods[m].per_trajectory_scene_error_m == v.per_trajectory_scene_error_m
        assert again.methods[m].keypoint_error_m == v.keypoint_error_m
    assert again.correlation == small_result.correlation
    assert again.traces == small_result.traces and again.seeds == small_result.seeds


def test_report_files(small_result: BenchmarkResult, tmp_path) -> None:
    md = tmp_path / "docs" / "results.md"
    paths = write_report(small_result, tmp_path / "out", markdown=md, command="kinedepth-viz benchmark ...")
    text = paths["json"].read_text()
    data = json.loads(text)
    assert data["methods"].keys() == small_result.methods.keys()
    # the file read back through the typed result gives the same bytes
    assert json.dumps(BenchmarkResult.from_json(data).to_json(), indent=2, allow_nan=False) + "\n" == text
    for name in ("scene_error_over_time", "ee_depth", "rel_vs_depth", "scene_error_bars"):
        png = paths[name]
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    text = md.read_text()
    table = [ln for ln in text.splitlines() if ln.startswith("| `")]
    assert len(table) == len(small_result.methods)  # Table I rows
    assert all(ln.count("|") == 7 + 4 for ln in table[: len(small_result.methods)])  # method, 7 γ, scene, ms
    assert "](../out/ee_depth.png)" in text
    assert f"Best estimator: `{best_method(small_result)}`" in text


def bench_result(errors: dict[str, float]) -> BenchmarkResult:
    """A one-trajectory result with these scene errors (names starting with "oracle" are oracles)."""

    def entry(e: float, oracle: bool) -> BenchmarkMethod:
        return BenchmarkMethod(
            description="",
            oracle=oracle,
            scene_error_m=e,
            scene_error_std_m=0.01,
            keypoint_error_m=(0.02,),
            keypoint_error_std_m=(0.0,),
            coverage=1.0,
            ms_per_frame=1.0,
            per_trajectory_scene_error_m=(e,),
        )

    return BenchmarkResult(
        BenchmarkConfig(1, 0, 2, 8, 6, 256, 1, TaskRegion()),
        Machine(2, "x", "3", "x"),
        1.0,
        ("hand",),
        (0,),
        {m: entry(e, m.startswith("oracle")) for m, e in errors.items()},
        Traces({}, 0, (), {}),
        None,
    )


def test_markdown_ablation_and_targets() -> None:
    res = bench_result({"kf": 0.20, "affine": 0.15, "kf_disparity_slow": 0.11, "oracle_poly2": 0.10})
    assert BenchmarkResult.from_json(res.to_json()) == res
    text = markdown_report(res)
    assert "Best estimator: `kf_disparity_slow`" in text
    assert "ratio **1.10** -> met" in text  # 0.11 / 0.10
    assert "ratio **0.73** (27 % below) -> met" in text  # 0.11 / 0.15
    assert "| inverse_affine + Σt 1e-5 I | `kf_disparity_slow` | 11.0 ± 1.0 | -9.0 | 1.10 | 0.73 |" in text


# ----------------------------------------------------------------------------- surface sampler
def test_surface_samples_have_the_robot_depth_of_an_independent_ray_cast(panda: RobotModel) -> None:
    cam = default_scenario().camera.to_camera()
    q = panda.home_q
    sampler = RobotSurfaceSampler(panda, num_samples=64, rng=0)
    rel = np.full((cam.height, cam.width), 2.0, dtype=np.float32)
    obs = sampler.observe(q, cam, rel)
    assert 0 < obs.num_keypoints <= 64 and obs.valid.all()
    np.testing.assert_allclose(obs.rel, 2.0)
    T = panda.fk(q)
    meshes = panda.link_meshes()
    posed = trimesh.util.concatenate([meshes[n].copy().apply_transform(T[n]) for n in meshes])
    d_base = cam.rays_cam(obs.uv_px) @ cam.T_base_cam[:3, :3].T
    origins = np.tile(cam.position_base, (len(d_base), 1))
    loc, ray, _ = posed.ray.intersects_location(
        origins, d_base / np.linalg.norm(d_base, axis=1, keepdims=True), multiple_hits=True
    )
    for k in range(len(d_base)):  # nearest hit along each ray, as camera z
        z = (loc[ray == k] - cam.position_base) @ cam.T_cam_base[2, :3]
        assert z.size and abs(z.min() - obs.depth_m[k]) < 1e-3
    again = RobotSurfaceSampler(panda, num_samples=64, rng=0).observe(q, cam, rel)
    np.testing.assert_array_equal(again.uv_px, obs.uv_px)


def test_interior_mask_erodes_a_square(panda: RobotModel) -> None:
    sampler = RobotSurfaceSampler(panda, stride=1, erode_px=2, edge_depth_m=0.05)
    depth = np.full((20, 20), np.inf)
    depth[5:15, 5:15] = 1.0
    depth[5:15, 10:15] = 1.2  # a depth step inside the square: its 2 px each side are edges
    want = np.zeros((20, 20), dtype=bool)
    want[7:13, 7:8] = True
    want[7:13, 12:13] = True
    np.testing.assert_array_equal(sampler.interior_mask(depth), want)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="unknown method"):
        run_benchmark(["nope"], trajectories=1, frames=1)
    with pytest.raises(ValueError, match="oracle"):
        run_benchmark(["oracle_poly2"], trajectories=1, frames=1)
    assert cli_run(["benchmark", "--trajectories", "0", "--out", "/tmp/x"]) == 2
    assert (
        cli_run(
            [
                "benchmark",
                "--method",
                "nope",
                "--frames",
                "1",
                "--trajectories",
                "1",
                "--out",
                "/tmp/x",
                "--no-progress",
            ]
        )
        == 2
    )
    assert all(spec.estimator in ("kf", "lstm", "hybrid", "lsq", "affine", "kf_disparity") for spec in METHODS.values())


def test_camera_bump_changes_a_trajectory_only_from_its_frame_on() -> None:
    """``events=("camera_bump",)`` bumps the camera at the middle frame: every score is the plain run's before
    it (same trajectory, same depth model) and differs from it on."""
    kw = dict(frames=6, width=80, height=60, surface_samples=64)
    plain = run_trajectory(3, ["kf", "affine"], **kw)
    bumped = run_trajectory(3, ["kf", "affine"], events=("camera_bump",), **kw)
    k = 3  # frames // 2
    assert set(plain.scores.methods) == set(bumped.scores.methods)
    for m, a in plain.scores.methods.items():
        b = bumped.scores.methods[m]
        np.testing.assert_array_equal(a.scene_error_m[:k], b.scene_error_m[:k])
        np.testing.assert_array_equal(a.keypoint_pred_m[:k], b.keypoint_pred_m[:k])
        assert not np.array_equal(a.scene_error_m[k:], b.scene_error_m[k:]), m
    np.testing.assert_array_equal(plain.scores.keypoint_gt_m[:k], bumped.scores.keypoint_gt_m[:k])
    with pytest.raises(
        ValueError, match="unknown event 'nope'; valid: camera_bump, camera_bump_recalibrated, object_moved, person"
    ):
        run_trajectory(3, ["kf"], events=("nope",), **kw)
    with pytest.raises(ValueError, match="unknown event 'nope'"):
        run_benchmark(["kf"], trajectories=1, frames=2, events=["nope"])


def test_events_through_the_cli_are_recorded(tmp_path, capsys, small_result: BenchmarkResult) -> None:
    out = tmp_path / "bench"
    argv = ["benchmark", "--trajectories", "1", "--frames", "3", "--width", "80", "--height", "60"]
    argv += ["--method", "kf", "--event", "camera_bump", "--event", "person", "--out", str(out), "--no-progress"]
    assert cli_run(argv) == 0
    data = json.loads((out / "benchmark.json").read_text())
    assert data["config"]["events"] == ["camera_bump", "person"]
    assert BenchmarkResult.from_json(data).config.events == ("camera_bump", "person")
    text = (out / "benchmark.md").read_text()
    assert "--event camera_bump --event person" in text and "scene events `camera_bump`, `person`" in text
    # no event: nothing written, and a result from before the field reads back without one
    cfg = small_result.to_json()["config"]
    assert "events" not in cfg and BenchmarkConfig.from_json(cfg).events == ()
    assert cli_run([*argv[:11], "--event", "rain", "--out", str(out), "--no-progress"]) == 2
    assert (
        "--event: unknown event 'rain'; valid: camera_bump, camera_bump_recalibrated, object_moved, person"
        in capsys.readouterr().err
    )
