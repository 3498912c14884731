"""Estimators of β against truth computed another way: closed-form Bayesian regression, filterpy,
chi-square consistency on a simulated stream of the model, known β of synthetic streams."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from filterpy.kalman import KalmanFilter
from scipy import stats

from kinedepth_viz.core.estimators.kalman import kalman_update
from kinedepth_viz.core.estimators.registry import ESTIMATORS, make_estimator
from kinedepth_viz.core.types import BetaEstimate, Observation

BETA = np.array([0.05, -0.4, 1.6])  # poly2 truth: Z in ~[0.6, 1.5] m for r in [0.5, 3]
AFFINE = np.array([0.5, 0.3])  # inverse_affine truth: Z = 1 / (0.5 r + 0.3)
R_GRID = np.linspace(0.5, 3.0, 50)
FAST_LSTM = dict(tau=3, hidden_size=16, mlp_hidden=16)


def poly2_stream(rng: np.random.Generator, frames: int, m: int = 7, noise: float = 0.01, beta=BETA):
    for t in range(frames):
        b = beta(t) if callable(beta) else beta
        r = rng.uniform(0.5, 3.0, m)
        yield Observation(rel=r, depth_m=np.polyval(b, r) + rng.normal(0, noise, m))


def depth_error(est: BetaEstimate, beta: np.ndarray) -> float:
    if est.family == "inverse_affine":
        return float(np.abs(1 / (est.mean[0] * R_GRID + est.mean[1]) - 1 / (beta[0] * R_GRID + beta[1])).max())
    return float(np.abs(np.polyval(est.mean, R_GRID) - np.polyval(beta, R_GRID)).max())


# ---------------------------------------------------------------- Kalman filter: exact truths


def test_kf_with_zero_process_noise_is_bayesian_linear_regression() -> None:
    rng = np.random.default_rng(0)
    sigma0 = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
    sigma_o = 0.02
    beta0 = np.array([0.1, 0.9, -0.2])
    kf = make_estimator("kf", sigma0=sigma0, sigma_t=0.0, sigma_o=sigma_o, beta0=tuple(beta0))
    info = np.linalg.inv(sigma0)
    vec = info @ beta0
    for _ in range(25):
        m = int(rng.integers(0, 9))  # variable keypoint count, including zero
        r = rng.uniform(0.3, 3.0, m)
        o = np.polyval(BETA, r) + rng.normal(0, 0.1, m)
        visible = rng.random(m) > 0.2
        est = kf.step(Observation(rel=r, depth_m=o, visible=visible))
        H = np.stack([r**2, r, np.ones_like(r)], axis=1)[visible]
        info += H.T @ H / sigma_o
        vec += H.T @ o[visible] / sigma_o
        cov = np.linalg.inv(info)
        np.testing.assert_allclose(est.cov, cov, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(est.mean, cov @ vec, rtol=1e-9, atol=1e-9)
        assert est.num_used == visible.sum()


def test_update_matches_filterpy() -> None:
    rng = np.random.default_rng(1)
    for n in (1, 3, 7):
        A = rng.normal(size=(3, 3))
        P = A @ A.T + 0.1 * np.eye(3)
        x = rng.normal(size=3)
        H = rng.normal(size=(n, 3))
        R = np.diag(rng.uniform(0.01, 0.1, n))
        z = rng.normal(size=n)
        ref = KalmanFilter(dim_x=3, dim_z=n)
        ref.x, ref.P = x.reshape(3, 1).copy(), P.copy()
        ref.update(z.reshape(n, 1), R=R, H=H)
        x_new, P_new, nis = kalman_update(x, P, z, H, R)
        np.testing.assert_allclose(x_new, ref.x.ravel(), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(P_new, ref.P, rtol=1e-10, atol=1e-12)
        assert nis == pytest.approx((ref.y.T @ np.linalg.inv(ref.S) @ ref.y).item(), rel=1e-10)


def test_kf_paper_defaults() -> None:
    kf = make_estimator("kf")
    est = kf.step(Observation(rel=np.zeros(0), depth_m=np.zeros(0)))  # predict only
    np.testing.assert_array_equal(est.mean, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(est.cov, 1.5 * np.eye(3))  # Σ0 + Σt = I + 0.5 I
    assert est.nis is None and est.num_used == 0
    assert kf.kf.F.tolist() == np.eye(3).tolist()  # the model lives in filterpy's KalmanFilter


def test_kf_nees_and_nis_are_chi_square_consistent() -> None:
    rng = np.random.default_rng(3)
    sigma0, sigma_t, sigma_o = np.diag([0.01, 0.05, 0.05]), np.diag([1e-4, 4e-4, 4e-4]), 0.01
    runs, frames, m = 40, 50, 5
    beta_mean = BETA + [0.0, 0.0, 3.0]  # depths far from 0, so no sample is dropped as o <= 0
    nees, nis, dof_nis = [], 0.0, 0
    for _ in range(runs):
        kf = make_estimator("kf", sigma0=sigma0, sigma_t=sigma_t, sigma_o=sigma_o, beta0=tuple(beta_mean))
        beta = rng.multivariate_normal(beta_mean, sigma0)
        for _ in range(frames):
            beta = beta + rng.multivariate_normal(np.zeros(3), sigma_t)
            r = rng.uniform(0.5, 3.0, m)
            est = kf.step(Observation(rel=r, depth_m=np.polyval(beta, r) + rng.normal(0, np.sqrt(sigma_o), m)))
            e = beta - est.mean
            nees.append(float(e @ np.linalg.solve(est.cov, e)))
            assert est.num_used == m
            nis += est.nis
            dof_nis += m
    k = len(nees)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], 3 * k) / k
    assert lo < np.mean(nees) < hi, (np.mean(nees), lo, hi)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], dof_nis)
    assert lo < nis < hi


def test_covariance_forms_are_equivalent() -> None:
    obs = list(poly2_stream(np.random.default_rng(4), 5))
    a = make_estimator("kf", sigma0=2.0, sigma_t=0.1, sigma_o=0.05)
    b = make_estimator("kf", sigma0=[2.0, 2.0, 2.0], sigma_t=np.diag([0.1] * 3), sigma_o=[0.05] * 7)
    for o in obs:
        ea, eb = a.step(o), b.step(o)
    np.testing.assert_allclose(ea.mean, eb.mean, rtol=1e-12)
    np.testing.assert_allclose(ea.cov, eb.cov, rtol=1e-12)


# ---------------------------------------------------------------- all estimators: synthetic truth


@pytest.mark.parametrize("name", ["kf", "lsq", "hybrid", "lstm"])
def test_poly2_estimators_recover_known_beta(name: str) -> None:
    kw = dict(FAST_LSTM, tau=10) if name in ("lstm", "hybrid") else {}
    est = make_estimator(name, **kw)
    errs = [depth_error(est.step(o), BETA) for o in poly2_stream(np.random.default_rng(5), 60)]
    tol = {"lstm": 0.03, "lsq": 0.04}.get(name, 0.02)  # lsq: one frame of 7 noisy keypoints
    assert np.mean(errs[-10:]) < tol, errs[-10:]


def test_kf_recovers_beta_parameters_with_small_process_noise() -> None:
    est = make_estimator("kf", sigma_t=1e-6, sigma_o=1e-4)  # the stream's true noise variance
    for o in poly2_stream(np.random.default_rng(6), 200):
        b = est.step(o)
    assert np.all(np.abs(b.mean - BETA) < 4 * b.std + 1e-3), (b.mean, b.std)
    assert np.all(b.std < 0.02)


@pytest.mark.parametrize("name", ["affine", "kf_disparity"])
def test_disparity_estimators_recover_known_affine(name: str) -> None:
    rng = np.random.default_rng(7)
    est = make_estimator(name, **({"sigma_t": 1e-6} if name == "kf_disparity" else {}))
    for _ in range(80):
        r = rng.uniform(0.5, 3.0, 7)
        b = est.step(Observation(rel=r, depth_m=1 / (AFFINE[0] * r + AFFINE[1]) + rng.normal(0, 0.005, 7)))
    assert b.family == "inverse_affine"
    np.testing.assert_allclose(b.mean, AFFINE, atol=0.03 if name == "affine" else 0.005)


def test_affine_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(8)
    r = np.linspace(0.5, 3.0, 7)
    z = 1 / (AFFINE[0] * r + AFFINE[1])
    est = make_estimator("affine", sigma_o=1e-4)
    means = np.array([est.step(Observation(rel=r, depth_m=z + rng.normal(0, 1e-2, 7))).mean for _ in range(4000)])
    np.testing.assert_allclose(np.cov(means.T), est.step(Observation(rel=r, depth_m=z)).cov, rtol=0.1)


@pytest.mark.parametrize("name", ["kf", "hybrid"])
def test_tracks_a_slowly_drifting_beta(name: str) -> None:
    def beta(t: int) -> np.ndarray:
        return BETA + np.array([0.02, -0.1, 0.2]) * np.sin(2 * np.pi * t / 150)

    kw = dict(FAST_LSTM, tau=10) if name == "hybrid" else dict(sigma_t=1e-3)  # hybrid: the paper's Σt
    est = make_estimator(name, **kw)
    errs = [
        depth_error(est.step(o), beta(t)) for t, o in enumerate(poly2_stream(np.random.default_rng(9), 150, beta=beta))
    ]
    assert np.mean(errs[30:]) < (0.06 if name == "hybrid" else 0.03), np.mean(errs[30:])
    static = make_estimator("kf", sigma_t=0.0)  # a filter that assumes a constant β lags behind
    errs0 = [
        depth_error(static.step(o), beta(t))
        for t, o in enumerate(poly2_stream(np.random.default_rng(9), 150, beta=beta))
    ]
    assert np.mean(errs[30:]) < 0.7 * np.mean(errs0[30:])


# ---------------------------------------------------------------- bad input never corrupts state


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_invalid_entries_are_ignored_exactly(name: str) -> None:
    kw = FAST_LSTM if name in ("lstm", "hybrid") else {}
    a, b = make_estimator(name, **kw), make_estimator(name, **kw)
    rng = np.random.default_rng(10)
    for o in poly2_stream(rng, 6):
        rel, dep = o.rel.copy(), o.depth_m.copy()
        rel[1], dep[2], dep[3] = np.nan, np.inf, -1.0  # three bad keypoints, marked visible
        ea = a.step(Observation(rel=rel, depth_m=dep))
        keep = np.ones(7, bool)
        keep[[1, 2, 3]] = False
        eb = b.step(Observation(rel=o.rel, depth_m=o.depth_m, visible=keep))
        np.testing.assert_allclose(ea.mean, eb.mean, rtol=1e-6, atol=1e-9)
        assert ea.num_used == eb.num_used == 4


@pytest.mark.parametrize("name", list(ESTIMATORS))
@pytest.mark.parametrize(
    "bad",
    [
        Observation(rel=np.full(7, np.nan), depth_m=np.ones(7)),
        Observation(rel=np.ones(7), depth_m=np.full(7, np.inf)),
        Observation(rel=np.zeros(0), depth_m=np.zeros(0)),
        Observation(rel=np.ones(7), depth_m=np.ones(7), visible=np.zeros(7, bool)),
        Observation(rel=np.full(7, 1e200), depth_m=np.ones(7)),  # r² overflows
    ],
    ids=["nan_rel", "inf_depth", "empty", "none_visible", "overflow"],
)
def test_bad_frames_keep_the_mean_and_stay_finite(name: str, bad: Observation) -> None:
    est = make_estimator(name, **(FAST_LSTM if name in ("lstm", "hybrid") else {}))
    for o in poly2_stream(np.random.default_rng(11), 4):
        before = est.step(o)
    after = est.step(bad)
    assert after.num_used == 0 and after.nis is None
    np.testing.assert_array_equal(after.mean, before.mean)
    assert np.all(np.isfinite(after.cov))
    np.linalg.cholesky(after.cov)
    follow = est.step(next(poly2_stream(np.random.default_rng(12), 1)))
    assert np.all(np.isfinite(follow.mean)) and follow.num_used == 7


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(sigma0=-1.0), "sigma0 must be positive definite"),
        (dict(sigma0=np.nan), "sigma0 must be finite"),
        (dict(sigma_t=[[1.0, 2.0], [2.0, 1.0]]), "sigma_t must be a scalar"),
        (dict(sigma_t=np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1]])), "positive semi-definite"),
        (dict(sigma_o=0.0), "sigma_o must be finite and > 0"),
        (dict(sigma_t=[[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]), "symmetric"),
        (dict(beta0=(1.0, 2.0)), "beta0 must be 3"),
        (dict(regressor="power"), "needs a regressor linear in beta"),
        (dict(sigma_q=1.0), "no option sigma_q; valid: sigma0, sigma_t, sigma_o"),
    ],
)
def test_kf_config_validation(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_estimator("kf", **kw)


def test_unknown_estimator_and_mismatched_keypoint_noise() -> None:
    with pytest.raises(ValueError, match="valid: kf, lstm, hybrid, lsq, affine, kf_disparity"):
        make_estimator("ukf")
    kf = make_estimator("kf", sigma_o=[0.03] * 5)
    before = kf.beta
    with pytest.raises(ValueError, match="sigma_o has 5 keypoints"):
        kf.step(next(poly2_stream(np.random.default_rng(0), 1)))
    np.testing.assert_array_equal(kf.beta, before)
    np.testing.assert_array_equal(kf.beta_cov, np.eye(3))  # not even predicted


def test_lsq_supports_nonlinear_families_and_holds_when_underdetermined() -> None:
    rng = np.random.default_rng(13)
    est = make_estimator("lsq", regressor="power")
    r = rng.uniform(0.5, 3.0, 7)
    b = est.step(Observation(rel=r, depth_m=1.2 * r**-0.8))
    np.testing.assert_allclose(b.mean, [1.2, -0.8], rtol=1e-6)
    held = est.step(Observation(rel=r[:1], depth_m=np.ones(1)))
    np.testing.assert_array_equal(held.mean, b.mean)
    assert held.num_used == 0


# ---------------------------------------------------------------- LSTM and hybrid specifics


def test_lstm_is_deterministic_and_reset_restarts() -> None:
    obs = list(poly2_stream(np.random.default_rng(14), 5))
    a, b = make_estimator("lstm", **FAST_LSTM), make_estimator("lstm", **FAST_LSTM)
    ra = [a.step(o).mean for o in obs]
    rb = [b.step(o).mean for o in obs]
    np.testing.assert_array_equal(ra, rb)
    a.reset()
    np.testing.assert_array_equal([a.step(o).mean for o in obs], ra)
    c = make_estimator("lstm", **FAST_LSTM, seed=1)
    assert not np.array_equal([c.step(o).mean for o in obs][-1], ra[-1])


def test_lstm_first_output_is_finite_and_starts_near_beta0() -> None:
    est = make_estimator("lstm", **dict(FAST_LSTM, tau=1))
    b = est.step(Observation(rel=np.array([1.0, 2.0, 3.0]), depth_m=np.array([50.0, 80.0, 120.0])))  # far off
    assert np.all(np.isfinite(b.mean)) and np.all(np.isfinite(b.cov))
    assert np.abs(b.mean - [0, 1, 0]).max() < 1.0


def test_lstm_masks_invisible_keypoints() -> None:
    est = make_estimator("lstm", **FAST_LSTM)
    obs = list(poly2_stream(np.random.default_rng(15), 3))
    est.step(obs[0])
    h_before = est._h[2].clone()
    hist_before = est._hist[2].copy()
    vis = np.ones(7, bool)
    vis[2] = False
    est.step(dataclasses.replace(obs[1], visible=vis))
    assert torch.equal(est._h[2], h_before)
    np.testing.assert_array_equal(est._hist[2], hist_before)
    assert not torch.equal(est._h[3], est._h[2])


def test_lstm_restores_the_callers_thread_count() -> None:
    before = torch.get_num_threads()
    est = make_estimator("lstm", **FAST_LSTM, num_threads=1)
    est.step(next(poly2_stream(np.random.default_rng(16), 1)))
    assert torch.get_num_threads() == before


def test_lstm_paper_defaults_over_30_frames() -> None:
    est = make_estimator("lstm")  # N = 10, hidden 128, lr 1e-2, τ = 20, δ = 1, α1 = α2 = 1
    cfg = est.config
    assert (cfg.history, cfg.hidden_size, cfg.lr, cfg.tau, cfg.huber_delta, cfg.alpha1, cfg.alpha2) == (
        10,
        128,
        1e-2,
        20,
        1.0,
        1.0,
        1.0,
    )
    errs = []
    for o in poly2_stream(np.random.default_rng(17), 30):
        b = est.step(o)
        np.linalg.cholesky(b.cov)  # positive definite every frame
        errs.append(depth_error(b, BETA))
    assert errs[-1] < 0.1 and np.mean(errs[-5:]) < np.mean(errs[:5])


def test_joint_lstm_ignores_what_a_masked_keypoint_shows() -> None:
    """One h over all keypoints (``lstm_joint``): an invisible keypoint's values never reach the network, so
    two streams that differ only there give the same β, and a visible difference does change it."""
    obs = list(poly2_stream(np.random.default_rng(19), 4))
    vis = np.ones(7, bool)
    vis[2] = False
    masked = [dataclasses.replace(o, visible=vis) for o in obs]
    other = [
        dataclasses.replace(o, rel=np.where(vis, o.rel, 99.0), depth_m=np.where(vis, o.depth_m, -5.0)) for o in masked
    ]
    a, b = make_estimator("lstm", input="joint", **FAST_LSTM), make_estimator("lstm", input="joint", **FAST_LSTM)
    ra = [a.step(o).mean for o in masked]
    np.testing.assert_array_equal(ra, [b.step(o).mean for o in other])
    c = make_estimator("lstm", input="joint", **FAST_LSTM)
    assert not np.array_equal([c.step(o).mean for o in obs][-1], ra[-1])  # keypoint 2 seen: another β
    with pytest.raises(ValueError, match="fixed set of keypoints"):
        c.step(next(poly2_stream(np.random.default_rng(20), 1, m=5)))


def test_joint_lstm_learns_the_relation_over_30_frames() -> None:
    est = make_estimator("lstm", input="joint")
    errs = [depth_error(est.step(o), BETA) for o in poly2_stream(np.random.default_rng(21), 30)]
    assert errs[-1] < 0.15 and np.mean(errs[-5:]) < np.mean(errs[:5])
    with pytest.raises(ValueError, match="input must be"):
        make_estimator("lstm", input="pooled")


def test_hybrid_prior_is_lstm_mean_with_sigma_t() -> None:
    """Hybrid posterior == one KF update of N(β_LSTM, Σt) with the frame's keypoints."""
    obs = list(poly2_stream(np.random.default_rng(18), 4))
    hyb = make_estimator("hybrid", **FAST_LSTM)
    lstm = make_estimator("lstm", **FAST_LSTM)
    for o in obs:
        h, b_lstm = hyb.step(o), lstm.step(o)
    H = np.stack([obs[-1].rel ** 2, obs[-1].rel, np.ones(7)], axis=1)
    P = 0.5 * np.eye(3)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + 0.03 * np.eye(7))
    np.testing.assert_allclose(h.mean, b_lstm.mean + K @ (obs[-1].depth_m - H @ b_lstm.mean), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(h.cov, (np.eye(3) - K @ H) @ P, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("name", list(ESTIMATORS))
def test_public_call_shape(name: str) -> None:
    """The documented call: Σ0 and Σo for every estimator, Σt where there is a motion model (a per-frame
    fit and the plain LSTM have none, and say so), then the map through the regressor."""
    from kinedepth_viz.core.regressors.registry import get_regressor

    kw = FAST_LSTM if name in ("lstm", "hybrid") else {}
    if name in ("lstm", "lsq", "affine"):
        with pytest.raises(ValueError, match=f"estimator {name!r} has no option sigma_t"):
            make_estimator(name, sigma_t=0.5, **kw)
    else:
        kw["sigma_t"] = 0.5
    est = make_estimator(name, sigma0=1.0, sigma_o=0.03, **kw)
    b = est.step(Observation(rel=np.linspace(0.5, 3.0, 7), depth_m=np.polyval(BETA, np.linspace(0.5, 3.0, 7))))
    p = get_regressor(est.family).num_params
    assert b.mean.shape == (p,) and b.cov.shape == (p, p) and b.family == est.family
    depth_m = get_regressor(b.family).apply(np.full((4, 5), 1.5), b.mean)
    assert depth_m.shape == (4, 5) and np.all(np.isfinite(depth_m))


# ---------------------------------------------------------------- disparity KF: noise model, gate, jumps, scale walk


def affine_stream(rng: np.random.Generator, frames: int, ab=AFFINE, m: int = 7, rel_noise: float = 0.01):
    """Keypoints whose disparity 1/o = a r + b carries a relative error (the depth model's)."""
    for t in range(frames):
        a, b = ab(t) if callable(ab) else ab
        r = rng.uniform(0.5, 3.0, m)
        disp = (a * r + b) * (1.0 + rng.normal(0, rel_noise, m))
        yield Observation(rel=r, depth_m=1.0 / disp)


def test_relative_noise_model_is_one_kalman_update_with_that_R() -> None:
    """R = diag(σ_rel / o² + floor²), checked against kalman_update on the same prior."""
    o = next(affine_stream(np.random.default_rng(30), 1))
    est = make_estimator("kf_disparity", sigma_t=0.0, noise_model="relative", sigma_rel=4e-4, disparity_floor=0.01)
    b = est.step(o)
    R = np.diag(4e-4 / o.depth_m**2 + 0.01**2)
    H = np.stack([o.rel, np.ones(7)], axis=1)
    x, P, nis = kalman_update(np.array([1.0, 0.0]), np.eye(2), 1.0 / o.depth_m, H, R)
    np.testing.assert_allclose(b.mean, x, rtol=1e-12)
    np.testing.assert_allclose(b.cov, P, rtol=1e-12, atol=1e-15)
    assert b.nis == pytest.approx(nis)


def test_relative_noise_model_is_nis_consistent() -> None:
    """σ_rel² = the stream's relative variance -> NIS/n ~ chi-square (mean 1) after burn-in."""
    rng = np.random.default_rng(31)
    est = make_estimator("kf_disparity", sigma_t=0.0, noise_model="relative", sigma_rel=0.01**2)
    nis, dof = 0.0, 0
    for t, o in enumerate(affine_stream(rng, 400, rel_noise=0.01)):
        b = est.step(o)
        if t >= 20:
            nis, dof = nis + b.nis, dof + b.num_used
    assert stats.chi2.cdf(nis, dof) == pytest.approx(0.5, abs=0.49)  # not in either 1 % tail
    assert depth_error(b, AFFINE) < 1e-3


def _with_outlier(o: Observation, k: int, factor: float) -> Observation:
    rel = o.rel.copy()
    rel[k] *= factor  # a thin link smeared into the background: r far off the affine relation
    return Observation(rel=rel, depth_m=o.depth_m)


@pytest.mark.parametrize("robust", [{"gate": 9.0}, {"huber": 2.0}])
def test_gate_and_huber_resist_injected_outliers(robust: dict) -> None:
    """Every 3rd frame one keypoint's r is 40 % low: gated/Huber β stays at the truth, the plain KF's does not."""
    kw = dict(sigma_t=1e-6, noise_model="relative", sigma_rel=0.01**2)
    plain, rob = make_estimator("kf_disparity", **kw), make_estimator("kf_disparity", **kw, **robust)
    n_out = 0
    for t, o in enumerate(affine_stream(np.random.default_rng(32), 90)):
        if t % 3 == 2 and t > 5:
            o, n_out = _with_outlier(o, t % 7, 0.6), n_out + 1
        bp, br = plain.step(o), rob.step(o)
    assert depth_error(br, AFFINE) < 0.01 < depth_error(bp, AFFINE)
    if "gate" in robust:
        assert rob.num_rejected >= n_out and rob.num_rejected <= n_out + 5  # the outliers, few inliers
        assert plain.num_rejected == 0


def test_jump_detection_recovers_a_scale_jump() -> None:
    """(a, b) x 1.3 at frame 40: a slow filter with the jump test re-acquires β; without it, it lags."""
    ab = lambda t: AFFINE * (1.3 if t >= 40 else 1.0)  # noqa: E731
    kw = dict(sigma_t=1e-8, noise_model="relative", sigma_rel=0.01**2, gate=9.0)
    slow, jump = make_estimator("kf_disparity", **kw), make_estimator("kf_disparity", **kw, jump_gate=4.0)
    for o in affine_stream(np.random.default_rng(33), 50, ab=ab):
        bs, bj = slow.step(o), jump.step(o)
    assert jump.num_jumps == 1 and slow.num_jumps == 0  # one jump, no false alarm in 49 frames
    truth = AFFINE * 1.3
    assert depth_error(bj, truth) < 0.01 < depth_error(bs, truth)


def test_scale_walk_adds_q_beta_beta_t_on_predict() -> None:
    est = make_estimator("kf_disparity", sigma0=0.2, sigma_t=1e-5, scale_walk=1e-3, beta0=(0.4, 0.1))
    est.predict()
    x = np.array([0.4, 0.1])
    np.testing.assert_allclose(est.beta_cov, 0.2 * np.eye(2) + 1e-5 * np.eye(2) + 1e-3 * np.outer(x, x), rtol=1e-12)


def test_scale_walk_tracks_a_common_scale_drift() -> None:
    """Truth (a, b) drifts by a common factor e^{0.02 t}: the scale walk follows it with Σt tiny."""
    ab = lambda t: AFFINE * np.exp(0.02 * t)  # noqa: E731
    kw = dict(sigma_t=1e-8, noise_model="relative", sigma_rel=0.01**2)
    plain, walk = make_estimator("kf_disparity", **kw), make_estimator("kf_disparity", **kw, scale_walk=1e-3)
    for o in affine_stream(np.random.default_rng(34), 60, ab=ab):
        bp, bw = plain.step(o), walk.step(o)
    truth = AFFINE * np.exp(0.02 * 59)
    assert depth_error(bw, truth) < 0.01 < depth_error(bp, truth)


def test_prior_on_shift_is_respected_with_no_spread_in_r() -> None:
    """All keypoints at one r: only a r + b is observed; a tight prior on b pins b and so a."""
    est = make_estimator("kf_disparity", sigma_t=0.0, sigma0=(1.0, 1e-8), beta0=(1.0, 0.3), sigma_o=1e-4)
    r = np.full(7, 2.0)
    for _ in range(20):
        b = est.step(Observation(rel=r, depth_m=1.0 / (AFFINE[0] * r + AFFINE[1])))
    np.testing.assert_allclose(b.mean, AFFINE, atol=1e-4)


@pytest.mark.parametrize(
    "bad",
    [
        {"noise_model": "cauchy"},
        {"sigma_rel": 0.0},
        {"disparity_floor": -1.0},
        {"gate": 0.0},
        {"huber": -1.0},
        {"jump_gate": float("nan")},
        {"jump_min_keypoints": 0},
        {"scale_walk": -1e-3},
        {"jump_cov": -1.0},
    ],
)
def test_disparity_kf_rejects_bad_options(bad: dict) -> None:
    with pytest.raises(ValueError):
        make_estimator("kf_disparity", **bad)


def test_disparity_kf_defaults_unchanged_by_new_options() -> None:
    """Options off == the plain disparity KF (the base class's step with Σo / o⁴)."""
    from kinedepth_viz.core.estimators.kalman import DisparityKalmanEstimator, KalmanEstimator

    a = make_estimator("kf_disparity", sigma_t=1e-3)
    b = make_estimator("kf_disparity", sigma_t=1e-3)
    for o in affine_stream(np.random.default_rng(35), 10):
        ea = a.step(o)
        eb = KalmanEstimator.step(b, o)  # the parent step: predict + update, no robust stage
    assert isinstance(b, DisparityKalmanEstimator)
    np.testing.assert_array_equal(ea.mean, eb.mean)
    np.testing.assert_array_equal(ea.cov, eb.cov)
