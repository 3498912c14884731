"""Metric depth and σ maps against a direct per-pixel h P hᵀ / delta method / Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from regressor_cases import KNOWN_BETAS

from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.pipeline import DepthPipeline, PipelineResult, metric_depth, variance_polynomial
from kinedepth_viz.core.regressors.registry import REGRESSORS, get_regressor
from kinedepth_viz.core.types import BetaEstimate, Observation

BETAS = KNOWN_BETAS


def random_cov(rng: np.random.Generator, p: int, scale: float = 0.01) -> np.ndarray:
    A = rng.normal(size=(p, p))
    return scale * (A @ A.T + 0.1 * np.eye(p))


@pytest.mark.parametrize("name", list(REGRESSORS))
def test_sigma_map_equals_direct_per_pixel_quadratic_form(name: str) -> None:
    rng = np.random.default_rng(0)
    reg = get_regressor(name)
    rel = rng.uniform(0.5, 3.0, (6, 5)).astype(np.float32)
    est = BetaEstimate(mean=BETAS[name], cov=random_cov(rng, reg.num_params), family=name)
    depth, sigma = metric_depth(rel, est)
    assert depth.dtype == np.float32 and sigma.dtype == np.float32 and depth.shape == (6, 5)
    for v in range(6):
        for u in range(5):
            r = float(rel[v, u])
            # Direct, per pixel: h = H(r) for linear families, else a central-difference Jacobian.
            if reg.is_linear:
                h = reg.design(np.array([r]))[0]
            else:
                b = np.asarray(BETAS[name], float)
                h = np.array(
                    [(reg.apply(r, b + e) - reg.apply(r, b - e)) / 2e-6 for e in 1e-6 * np.eye(reg.num_params)]
                )
            assert sigma[v, u] == pytest.approx(np.sqrt(h @ est.cov @ h), rel=1e-5)
            assert depth[v, u] == pytest.approx(reg.apply(r, BETAS[name]), rel=1e-6)


def test_poly2_sigma_matches_monte_carlo() -> None:
    rng = np.random.default_rng(1)
    cov = random_cov(rng, 3)
    rel = np.linspace(0.2, 3.0, 8).reshape(2, 4)
    _, sigma = metric_depth(rel, BetaEstimate(mean=BETAS["poly2"], cov=cov))
    samples = rng.multivariate_normal(BETAS["poly2"], cov, 20_000)
    mc = np.std([np.polyval(b, rel) for b in samples], axis=0)
    np.testing.assert_allclose(sigma, mc, rtol=0.03)


def test_variance_polynomial_against_numpy_poly_arithmetic() -> None:
    P = random_cov(np.random.default_rng(2), 3)
    r = np.linspace(-2, 2, 9)
    H = np.stack([r**2, r, np.ones_like(r)], axis=1)
    np.testing.assert_allclose(np.polyval(variance_polynomial(P, 2), r), np.einsum("ni,ij,nj->n", H, P, H), rtol=1e-12)


def test_family_mismatch_and_shape_errors() -> None:
    est = BetaEstimate(mean=BETAS["poly2"], cov=np.eye(3))
    with pytest.raises(ValueError, match="needs 2"):
        metric_depth(np.ones((2, 2)), est, regressor="linear")
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        metric_depth(np.ones(4), est)


def test_non_finite_pixels_stay_local() -> None:
    rel = np.ones((3, 3), np.float32)
    rel[1, 1] = np.nan
    depth, sigma = metric_depth(rel, BetaEstimate(mean=BETAS["poly2"], cov=np.eye(3)))
    assert np.isnan(depth[1, 1]) and np.isnan(sigma[1, 1])
    assert np.isfinite(depth).sum() == 8 and np.isfinite(sigma).sum() == 8


def test_pipeline_normalize_is_invariant_to_affine_flicker() -> None:
    """With "normalize", an MDE whose whole map is rescaled and shifted gives the same metric depth."""
    rng = np.random.default_rng(3)
    disp = rng.uniform(0.3, 2.0, (20, 30))
    uv = rng.integers(0, 20, (7, 2))
    depth_gt = 1.0 / disp
    results = []
    for scale, shift in [(1.0, 0.0), (3.0, 0.5)]:
        pipe = DepthPipeline(make_estimator("lsq", regressor="inverse_affine"), transform="normalize")
        rel = scale * disp + shift
        obs = Observation(rel=rel[uv[:, 0], uv[:, 1]], depth_m=depth_gt[uv[:, 0], uv[:, 1]])
        results.append(pipe.step(obs, rel))
    assert isinstance(results[0], PipelineResult)
    np.testing.assert_allclose(results[0].depth_m, results[1].depth_m, rtol=1e-4)


def test_pipeline_end_to_end_recovers_metric_depth() -> None:
    rng = np.random.default_rng(4)
    beta = np.array([0.05, -0.4, 1.6])
    rel = rng.uniform(0.5, 3.0, (24, 32)).astype(np.float32)
    truth = np.polyval(beta, rel.astype(np.float64))
    pipe = DepthPipeline(make_estimator("kf", sigma_o=1e-4, sigma_t=1e-6))
    for _ in range(30):
        v, u = rng.integers(0, 24, 7), rng.integers(0, 32, 7)
        res = pipe.step(Observation(rel=rel[v, u], depth_m=truth[v, u] + rng.normal(0, 0.01, 7)), rel)
    err = np.abs(res.depth_m - truth)
    assert err.mean() < 0.01
    assert np.mean(err < 3 * res.sigma_m + 1e-3) > 0.95  # σ map is a credible error bound
    with pytest.raises(ValueError, match="does not match"):
        DepthPipeline(make_estimator("kf"), regressor="linear")


def test_oracle_recovers_the_generating_model() -> None:
    from kinedepth_viz.core.estimators.baselines import oracle_estimate

    rng = np.random.default_rng(5)
    rel = rng.uniform(0.5, 3.0, (40, 50))
    gt = 1.0 / (0.5 * rel + 0.3)
    gt[:5] = np.inf  # unknown depth rows are ignored
    est = oracle_estimate(rel, gt * (1 + rng.normal(0, 1e-3, gt.shape)), regressor="inverse_affine")
    np.testing.assert_allclose(est.mean, [0.5, 0.3], atol=2e-3)
    assert est.num_used == 35 * 50 and est.family == "inverse_affine"
    with pytest.raises(ValueError, match="same shape"):
        oracle_estimate(rel, gt[:3])
