"""Regressor families: fit recovers known parameters, apply/design/jacobian agree, transforms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from regressor_cases import KNOWN_BETAS

from kinedepth_viz.core.regressors.base import RelStats, transform_rel
from kinedepth_viz.core.regressors.registry import REGRESSORS, get_regressor

TRUTH = KNOWN_BETAS


def test_registry_has_the_paper_families_and_inverse_affine() -> None:
    assert set(REGRESSORS) == set(TRUTH)
    for name, reg in REGRESSORS.items():
        assert reg.name == name
        assert reg.default_beta.shape == (reg.num_params,)
        assert len(reg.param_names) == reg.num_params


def test_unknown_name_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="poly2.*inverse_affine"):
        get_regressor("cubic")


def test_poly2_default_is_identity_and_matches_numpy_polyval() -> None:
    reg = get_regressor("poly2")
    r = np.linspace(-2, 5, 11)
    np.testing.assert_allclose(reg.apply(r, reg.default_beta), r)
    np.testing.assert_allclose(reg.apply(r, TRUTH["poly2"]), np.polyval(TRUTH["poly2"], r), rtol=1e-13)
    np.testing.assert_allclose(reg.design(r), np.stack([r**2, r, np.ones_like(r)], axis=1))


@pytest.mark.parametrize("name", list(TRUTH))
def test_fit_recovers_known_parameters(name: str) -> None:
    reg = get_regressor(name)
    r = np.linspace(0.5, 3.0, 60)
    z = reg.apply(r, TRUTH[name])
    np.testing.assert_allclose(reg.fit(r, z), TRUTH[name], rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("name", list(TRUTH))
def test_fit_with_noise_is_close(name: str) -> None:
    reg = get_regressor(name)
    rng = np.random.default_rng(1)
    r = rng.uniform(0.5, 3.0, 2000)
    z = reg.apply(r, TRUTH[name]) + rng.normal(0, 1e-3, r.size)
    fit = reg.fit(r, z)
    # Compare in depth space (parameters of some families are weakly identified).
    rr = np.linspace(0.5, 3.0, 50)
    np.testing.assert_allclose(reg.apply(rr, fit), reg.apply(rr, TRUTH[name]), atol=2e-3)


@pytest.mark.parametrize("name", list(TRUTH))
def test_jacobian_matches_finite_differences(name: str) -> None:
    reg = get_regressor(name)
    r = np.linspace(0.5, 3.0, 13).reshape(13, 1)  # any shape: (13, 1) -> (13, 1, P)
    beta = np.asarray(TRUTH[name], dtype=float)
    J = reg.jacobian(r, beta)
    assert J.shape == (13, 1, reg.num_params)
    eps = 1e-6
    for k in range(reg.num_params):
        d = np.zeros_like(beta)
        d[k] = eps
        num = (reg.apply(r, beta + d) - reg.apply(r, beta - d)) / (2 * eps)
        np.testing.assert_allclose(J[..., k], num, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", [n for n, r in REGRESSORS.items() if r.is_linear])
def test_linear_families_apply_equals_design_times_beta(name: str) -> None:
    reg = get_regressor(name)
    r = np.linspace(0.5, 3.0, 24).reshape(4, 6)
    np.testing.assert_allclose(reg.apply(r, TRUTH[name]), reg.design(r) @ np.asarray(TRUTH[name]), rtol=1e-13)


def test_nonlinear_family_has_no_design() -> None:
    with pytest.raises(TypeError):
        get_regressor("power").design(np.ones(3))


def test_undefined_regions_are_nan_not_errors() -> None:
    r = np.array([-1.0, 0.0, 1.0])
    assert np.isnan(get_regressor("power").apply(r, [1.0, 0.5])[:2]).all()
    assert np.isnan(get_regressor("log").apply(r, [1.0, 0.0])[:2]).all()
    z = get_regressor("inverse_affine").apply(r, [1.0, 0.0])
    assert np.isnan(z[:2]).all() and z[2] == 1.0


def test_fit_ignores_non_finite_samples_and_checks_count() -> None:
    reg = get_regressor("poly2")
    r = np.array([0.5, 1.0, np.nan, 2.0, 3.0])
    z = np.polyval(TRUTH["poly2"], r)
    z[3] = np.inf
    np.testing.assert_allclose(reg.fit(r, z), TRUTH["poly2"], atol=1e-10)
    with pytest.raises(ValueError, match="at least 3"):
        reg.fit([1.0, 2.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="beta must have shape"):
        reg.apply(r, [1.0, 2.0])


def test_inverse_affine_fit_is_disparity_least_squares() -> None:
    rng = np.random.default_rng(2)
    r = rng.uniform(0.2, 4.0, 40)
    z = 1.0 / (0.5 * r + 0.3) * (1 + rng.normal(0, 0.01, r.size))
    X = np.stack([r, np.ones_like(r)], axis=1)
    expected = np.linalg.solve(X.T @ X, X.T @ (1 / z))  # the 2x2 normal equations
    np.testing.assert_allclose(get_regressor("inverse_affine").fit(r, z), expected, rtol=1e-10)


@settings(max_examples=60, deadline=None)
@given(
    b2=st.floats(-2, 2),
    b1=st.floats(-5, 5),
    b0=st.floats(-5, 5),
    lo=st.floats(-3, 3),
    width=st.floats(0.5, 5),
    n=st.integers(3, 40),
)
def test_poly2_fit_apply_roundtrip(b2: float, b1: float, b0: float, lo: float, width: float, n: int) -> None:
    reg = get_regressor("poly2")
    r = np.linspace(lo, lo + width, n)
    beta = np.array([b2, b1, b0])
    fit = reg.fit(r, reg.apply(r, beta))
    np.testing.assert_allclose(
        reg.apply(r, fit), reg.apply(r, beta), atol=1e-8 * (1 + np.abs(beta).sum()) * (1 + r.max() ** 2)
    )


def test_rel_transforms() -> None:
    r = np.array([[0.5, 1.0], [2.0, 4.0]])
    np.testing.assert_array_equal(transform_rel(r, "identity"), r)
    np.testing.assert_allclose(transform_rel(r, "invert"), 1.0 / r)
    assert np.isnan(transform_rel(np.array([0.0, -1.0]), "invert")).all()
    stats = RelStats.from_map(r)
    lo, hi = np.percentile(r, [2, 98])
    assert (stats.lo, stats.hi) == pytest.approx((lo, hi))
    np.testing.assert_allclose(transform_rel(r, "normalize", stats=stats), (r - lo) / (hi - lo))
    # Normalising removes an affine change of the map (same keypoints, same scene).
    np.testing.assert_allclose(transform_rel(3 * r + 1, "normalize"), transform_rel(r, "normalize"), atol=1e-12)
    with pytest.raises(ValueError, match="identity, normalize, invert"):
        transform_rel(r, "log")  # type: ignore[arg-type]


def test_rational_fit_never_worse_than_the_nested_line() -> None:
    # Z = (a r + b) / (c r + 1) contains every line (c = 0): its least-squares fit must match or
    # beat the line's, even on noisy data where the linearised first guess puts the pole c r + 1 = 0
    # inside the samples (seen on simulated depth maps: fit 0.1 % against the line's 69 %).
    from kinedepth_viz.core.regressors.registry import get_regressor

    rng = np.random.default_rng(3)
    for _ in range(20):
        r = rng.uniform(0.5, 4.0, size=400)
        z = 2.5 / (r + 0.3) + rng.normal(0.0, 0.25, size=r.size)  # disparity-like, heavy noise
        sse = {}
        for name in ("linear", "rational"):
            reg = get_regressor(name)
            sse[name] = float(np.sum((reg.apply(r, reg.fit(r, z)) - z) ** 2))
        assert sse["rational"] <= sse["linear"] * (1 + 1e-9)
