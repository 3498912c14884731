"""Tests of kinedepth_viz.eval.recording_eval: metrics on hand-computed depth maps, oracles on exact models,
and the recording-level ``eval`` / ``fit-table`` on a tiny simulated recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.regressors.registry import get_regressor
from kinedepth_viz.eval.metrics import (
    TaskRegion,
    fit_percent,
    keypoint_abs_errors,
    oracle_beta,
    oracle_depth,
    r_squared,
    sample_nearest,
    scene_abs_error,
)
from kinedepth_viz.eval.recording_eval import evaluate_recording
from kinedepth_viz.eval.schema_recording import FitTable, RecordingEvaluation

W, H = 40, 30


def _ramp_gt() -> np.ndarray:
    """GT depth Z(u, v) = 1 + 0.01 u (metres)."""
    u = np.arange(W, dtype=np.float64)
    return np.tile(1.0 + 0.01 * u, (H, 1))


# ----------------------------------------------------------------------------- sampling
def test_sample_nearest_uses_pixel_centre_convention() -> None:
    img = np.arange(H * W, dtype=np.float64).reshape(H, W)
    uv = np.array([[1.4, 0.6], [-0.4, 0.0], [-0.6, 0.0], [W - 0.6, H - 0.6], [W - 0.5, 0.0], [np.nan, 1.0]])
    got = sample_nearest(img, uv)
    np.testing.assert_array_equal(got[:4], [1 * W + 1, 0, np.nan, (H - 1) * W + (W - 1)])
    assert np.isnan(got[4]) and np.isnan(got[5])


# ----------------------------------------------------------------------------- keypoint error
def test_keypoint_errors_for_known_scale_error() -> None:
    gt = _ramp_gt()
    rel = gt.copy()  # a "relative" depth equal to metric depth
    pred = get_regressor("poly2").apply(rel, [0.0, 1.1, 0.0])  # 10 % too far everywhere
    uv = np.array([[0.0, 0.0], [10.2, 5.0], [39.0, 29.0], [20.0, 10.0]])
    vis = np.array([True, True, True, False])
    err = keypoint_abs_errors(pred, gt, uv, vis)
    np.testing.assert_allclose(err[:3], 0.1 * (1.0 + 0.01 * np.array([0.0, 10.0, 39.0])), rtol=1e-12)
    assert np.isnan(err[3])  # not visible: skipped


def test_keypoint_errors_nan_where_gt_missing_or_outside() -> None:
    gt = _ramp_gt()
    gt[3, 4] = np.inf
    err = keypoint_abs_errors(gt + 0.2, gt, np.array([[4.0, 3.0], [100.0, 3.0], [5.0, 3.0]]))
    assert np.isnan(err[0]) and np.isnan(err[1])
    assert err[2] == pytest.approx(0.2)


# ----------------------------------------------------------------------------- scene error
def test_scene_error_mean_over_region_and_coverage() -> None:
    gt = _ramp_gt()
    pred = gt * 1.1
    mask = np.zeros((H, W), dtype=bool)
    mask[:, :10] = True  # columns u = 0..9
    mae, cov = scene_abs_error(pred, gt, mask)
    assert mae == pytest.approx(0.1 * np.mean(1.0 + 0.01 * np.arange(10)))  # = 0.1045
    assert mae == pytest.approx(0.1045)
    assert cov == 1.0
    pred[:, :5] = np.nan  # half the region without prediction: missing, not zero error
    mae, cov = scene_abs_error(pred, gt, mask)
    assert mae == pytest.approx(0.1 * np.mean(1.0 + 0.01 * np.arange(5, 10)))
    assert cov == pytest.approx(0.5)
    assert np.isnan(scene_abs_error(pred, gt, np.zeros_like(mask))[0])


# ----------------------------------------------------------------------------- task region
def _down_camera() -> PinholeCamera:
    # Looking straight down at the plane z = 0 from 2 m: image right = base +x, image down = base -y.
    return PinholeCamera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), width=W, height=H, fx=20.0, up_base=(0.0, 1.0, 0.0))


def test_task_region_mask_matches_hand_geometry() -> None:
    cam = _down_camera()
    gt = np.full((H, W), 2.0)  # the plane z = 0
    gt[0, 0] = np.inf  # no surface: never in the region
    region = TaskRegion(lower_base=(-0.5, -10.0, -0.01), upper_base=(0.5, 10.0, 0.01))
    mask = region.mask(cam, gt)
    u = np.arange(W)
    cx, fx = cam.K[0, 2], cam.K[0, 0]
    x_base = 2.0 * (u - cx) / fx  # camera x = base x here
    expected = np.tile(np.abs(x_base) <= 0.5 + 1e-12, (H, 1))
    expected[0, 0] = False
    np.testing.assert_array_equal(mask, expected)
    assert expected.sum() > 0
    # A box above the plane holds no pixel of it.
    assert not TaskRegion(lower_base=(-1, -1, 0.1), upper_base=(1, 1, 1)).mask(cam, gt).any()


def test_task_region_rejects_bad_boxes() -> None:
    with pytest.raises(ValueError, match="exceed"):
        TaskRegion(lower_base=(0, 0, 0), upper_base=(1, 1, 0))
    with pytest.raises(ValueError, match="camera size"):
        TaskRegion().mask(_down_camera(), np.ones((3, 3)))


# ----------------------------------------------------------------------------- oracles and fits
def test_oracle_poly2_recovers_exact_polynomial() -> None:
    rng = np.random.default_rng(0)
    rel = rng.uniform(0.0, 1.0, size=(H, W))
    gt = 0.5 * rel**2 - 1.0 * rel + 3.0
    mask = np.ones((H, W), dtype=bool)
    mask[:5] = False
    gt[:5] = 100.0  # outside the region: must not influence the fit
    beta = oracle_beta(rel, gt, mask, "poly2")
    np.testing.assert_allclose(beta, [0.5, -1.0, 3.0], atol=1e-9)
    depth, _ = oracle_depth(rel, gt, mask, "poly2")
    assert scene_abs_error(depth, gt, mask)[0] < 1e-9


def test_oracle_affine_recovers_scale_and_shift_in_disparity() -> None:
    rng = np.random.default_rng(1)
    rel = rng.uniform(0.1, 1.0, size=(H, W))
    gt = 1.0 / (2.0 * rel + 0.5)
    mask = np.ones((H, W), dtype=bool)
    np.testing.assert_allclose(oracle_beta(rel, gt, mask, "inverse_affine"), [2.0, 0.5], atol=1e-9)


def test_r_squared_hand_case() -> None:
    assert r_squared([1.0, 2.0, 4.0], [1.0, 2.0, 3.0]) == pytest.approx(0.5)  # 1 - 1/2
    assert np.isnan(r_squared([1.0], [1.0]))


def test_fit_percent_exact_and_misspecified() -> None:
    r = np.linspace(0.1, 1.0, 200)
    z = 0.5 * r**2 - r + 3.0
    assert fit_percent(r, z, "poly2")[0] == pytest.approx(100.0)
    lin, _ = fit_percent(r, z, "linear")
    # Hand check of the linear fit's R² against numpy's polyfit.
    p = np.polyfit(r, z, 1)
    assert lin == pytest.approx(100.0 * r_squared(np.polyval(p, r), z), rel=1e-9)
    assert lin < 100.0


# ----------------------------------------------------------------------------- on a recording
def test_eval_cli_json_and_oracle_against_independent_fit(tiny_sim_recording, tmp_path) -> None:
    from kinedepth_viz.cli.main import run
    from kinedepth_viz.io.recording.reader import Recording

    out = tmp_path / "eval.json"
    rc = run(
        [
            "eval",
            "--data",
            str(tiny_sim_recording),
            "--method",
            "kf",
            "lsq",
            "affine",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["frames"] == 4
    assert set(res["methods"]) == {"kf", "lsq", "affine", "oracle_poly2", "oracle_affine"}
    m = len(res["keypoint_names"])
    for name, r in res["methods"].items():
        assert len(r["keypoint_error_m"]) == m, name
        assert r["scene_error_m"] is not None and 0.0 <= r["scene_error_m"] < 5.0, name
        assert 0.0 < r["scene_coverage"] <= 1.0
    assert any(e is not None for e in res["methods"]["kf"]["keypoint_error_m"])

    # Truth computed another way: numpy's polyfit on the region of each frame, then the MAE.
    rec = Recording.open(tiny_sim_recording)
    region = TaskRegion()
    maes = []
    for f in rec:
        mask = region.mask(f.camera, f.depth_gt_m) & np.isfinite(f.depth_rel)
        r = f.depth_rel[mask].astype(np.float64)
        z = f.depth_gt_m[mask].astype(np.float64)
        maes.append(np.mean(np.abs(np.polyval(np.polyfit(r, z, 2), r) - z)))
    assert res["methods"]["oracle_poly2"]["scene_error_m"] == pytest.approx(np.mean(maes), rel=1e-6)
    # the typed result reads the file back to the same bytes
    assert json.dumps(RecordingEvaluation.from_json(res).to_json(), indent=2, allow_nan=False) + "\n" == out.read_text()

    # skipped frames are stepped (the same final β) but not scored (the oracle's mean over the rest)
    skipped = evaluate_recording(tiny_sim_recording, ["kf"], skip_frames=2)
    assert skipped.frames == 4 and skipped.scored_frames == 2
    assert skipped.methods["kf"].final_beta == tuple(res["methods"]["kf"]["final_beta"])
    assert max(skipped.methods["kf"].keypoint_frames) <= 2
    assert skipped.methods["oracle_poly2"].scene_error_m == pytest.approx(np.mean(maes[2:]), rel=1e-6)


def test_fit_table_cli_nested_families_and_independent_r2(tiny_sim_recording, tmp_path) -> None:
    from kinedepth_viz.cli.main import run
    from kinedepth_viz.eval.recording_eval import PAPER_FIT_FAMILIES
    from kinedepth_viz.io.recording.reader import Recording

    out = tmp_path / "fit.json"
    assert (
        run(["fit-table", "--data", str(tiny_sim_recording), "--json", str(out), "--no-progress", "--stride", "4"]) == 0
    )
    res = json.loads(out.read_text())
    fams = res["families"]
    assert set(PAPER_FIT_FAMILIES) <= set(fams)
    # poly2 contains the linear model: its least-squares R² cannot be lower.
    assert fams["poly2"]["fit_percent"] >= fams["linear"]["fit_percent"] - 1e-9
    # Independent pooled R² of the polynomial with numpy.
    rec = Recording.open(tiny_sim_recording)
    rs, zs = [], []
    for f in rec:
        mask = TaskRegion().mask(f.camera, f.depth_gt_m)[::4, ::4]
        rel, gt = f.depth_rel[::4, ::4], f.depth_gt_m[::4, ::4]
        keep = mask & np.isfinite(rel)
        rs.append(rel[keep].astype(np.float64))
        zs.append(gt[keep].astype(np.float64))
    r, z = np.concatenate(rs), np.concatenate(zs)
    assert res["samples"] == r.size
    expected = 100.0 * r_squared(np.polyval(np.polyfit(r, z, 2), r), z)
    assert fams["poly2"]["fit_percent"] == pytest.approx(expected, rel=1e-6)
    assert json.dumps(FitTable.from_json(res).to_json(), indent=2, allow_nan=False) + "\n" == out.read_text()


def test_eval_cli_bad_input_one_line(tmp_path, capsys) -> None:
    from kinedepth_viz.cli.main import run

    rc = run(["eval", "--data", str(tmp_path / "missing"), "--json", str(tmp_path / "x.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and err[0].startswith("kinedepth-viz: error:")
    rc = run(["eval", "--data", str(tmp_path), "--method", "nope", "--json", str(tmp_path / "x.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and "nope" in err[0]
