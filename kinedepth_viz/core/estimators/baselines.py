"""Per-frame baselines: no memory, one fit per frame on that frame's valid keypoints.

- ``LsqEstimator`` ("lsq"): least squares of the same regressor family as the filters. Linear
  families: generalised least squares with Σo, cov = (Hᵀ R⁻¹ H)⁻¹. Others: ``Regressor.fit`` and
  the Gauss-Newton covariance (Jᵀ R⁻¹ J)⁻¹ at the fit.
- ``AffineEstimator`` ("affine"): the MiDaS/DPT alignment, scale and shift in disparity space,
  1/o = a r + b by the 2x2 normal equations (unweighted, as the field does). Its covariance is the
  sandwich (XᵀX)⁻¹ Xᵀ D X (XᵀX)⁻¹ with D = diag(Σo / o⁴), the depth noise carried to disparity.

- ``oracle_estimate``: not an online estimator; the family's best β for one frame, fitted to
  ground-truth depth pixels (the upper bound an evaluation compares against).

With fewer usable keypoints than parameters (or a degenerate set) a baseline holds its last
estimate (initially the regressor's default with covariance ``sigma0``) and reports num_used = 0.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..regressors.registry import get_regressor
from ..types import BetaEstimate, Observation
from .base import (
    CovarianceLike,
    as_covariance,
    check_observation_noise,
    noise_solve,
    observation_noise,
    usable_keypoints,
)


@dataclasses.dataclass(frozen=True)
class LsqConfig:
    """Configuration of ``LsqEstimator``."""

    regressor: str = "poly2"
    """Regressor family fitted per frame (any family of ``core.regressors.registry.REGRESSORS``)."""
    sigma_o: CovarianceLike = 0.03
    """Σo (m²) per keypoint, scalar, (M,) or (M, M): weights and covariance of the fit."""
    sigma0: CovarianceLike = 1.0
    """Covariance reported before the first successful fit."""


class _HoldingEstimator:
    """Shared state of the per-frame baselines: the last good estimate, held when a fit fails."""

    family: str

    def _init_hold(self, default_beta: np.ndarray, sigma0: CovarianceLike) -> None:
        self._beta_init = default_beta.copy()
        self._cov_init = as_covariance(sigma0, default_beta.shape[0], "sigma0")
        self.reset()

    def reset(self) -> None:
        """Forget the held estimate."""
        self._last = BetaEstimate(mean=self._beta_init.copy(), cov=self._cov_init.copy(), family=self.family)

    def _hold(self) -> BetaEstimate:
        return dataclasses.replace(self._last, nis=None, num_used=0)

    def _commit(self, beta: np.ndarray, cov: np.ndarray, n: int) -> BetaEstimate:
        cov = 0.5 * (cov + cov.T)
        if not (np.all(np.isfinite(beta)) and np.all(np.isfinite(cov))):
            return self._hold()
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            return self._hold()
        self._last = BetaEstimate(mean=beta, cov=cov, family=self.family, nis=None, num_used=n)
        return self._last


class LsqEstimator(_HoldingEstimator):
    """Per-frame least squares of the regressor on the valid keypoints."""

    def __init__(self, config: LsqConfig | None = None) -> None:
        self.config = config if config is not None else LsqConfig()
        self.regressor = get_regressor(self.config.regressor)
        self.family = self.regressor.name
        self._sigma_o = check_observation_noise(self.config.sigma_o)
        self._init_hold(self.regressor.default_beta, self.config.sigma0)

    def step(self, obs: Observation) -> BetaEstimate:
        """Fit this frame alone."""
        reg = self.regressor
        p = reg.num_params
        if reg.is_linear:
            with np.errstate(over="ignore", invalid="ignore"):
                design = reg.design(obs.rel)
            idx = usable_keypoints(obs, design)
        else:
            idx = usable_keypoints(obs)
        R = observation_noise(self._sigma_o, idx, obs.num_keypoints)
        if idx.size < p:
            return self._hold()
        r, o = obs.rel[idx], obs.depth_m[idx]
        try:
            if reg.is_linear:
                H = design[idx]
                info = H.T @ noise_solve(R, H)
                if np.linalg.cond(info) > 1e12:
                    return self._hold()
                cov = np.linalg.inv(info)
                beta = cov @ (H.T @ noise_solve(R, o))
            else:
                beta = reg.fit(r, o)
                J = reg.jacobian(r, beta)
                info = J.T @ noise_solve(R, J)
                if not np.all(np.isfinite(info)) or np.linalg.cond(info) > 1e12:
                    return self._hold()
                cov = np.linalg.inv(info)
        except (np.linalg.LinAlgError, ValueError):
            return self._hold()
        return self._commit(beta, cov, idx.size)


@dataclasses.dataclass(frozen=True)
class AffineConfig:
    """Configuration of ``AffineEstimator`` (β = [a, b] of Z = 1 / (a r + b))."""

    sigma_o: CovarianceLike = 0.03
    """Σo (m²) per keypoint, scalar or (M,), for the reported covariance only (the fit is unweighted)."""
    sigma0: CovarianceLike = 1.0
    """Covariance reported before the first successful fit."""


class AffineEstimator(_HoldingEstimator):
    """MiDaS-style per-frame scale and shift in disparity space (2x2 normal equations)."""

    def __init__(self, config: AffineConfig | None = None) -> None:
        self.config = config if config is not None else AffineConfig()
        if np.asarray(self.config.sigma_o).ndim > 1:
            raise ValueError("affine: sigma_o must be a scalar or an (M,) per-keypoint variance")
        self._sigma_o = check_observation_noise(self.config.sigma_o)
        self.regressor = get_regressor("inverse_affine")
        self.family = self.regressor.name
        self._init_hold(self.regressor.default_beta, self.config.sigma0)

    def step(self, obs: Observation) -> BetaEstimate:
        """Solve [Σr² Σr; Σr n] [a b]ᵀ = [Σr d; Σd] with d = 1/o."""
        idx = usable_keypoints(obs)
        if idx.size < 2:
            return self._hold()
        r, o = obs.rel[idx], obs.depth_m[idx]
        d = 1.0 / o
        n = float(idx.size)
        with np.errstate(over="ignore", invalid="ignore"):  # overflow -> non-finite det -> hold
            s_r, s_rr, s_d, s_rd = r.sum(), (r * r).sum(), d.sum(), (r * d).sum()
            det = s_rr * n - s_r * s_r
        if not np.isfinite(det) or det <= 1e-12 * max(1.0, s_rr * n):
            return self._hold()  # all keypoints at (nearly) the same r: scale and shift not separable
        a = (n * s_rd - s_r * s_d) / det
        b = (s_rr * s_d - s_r * s_rd) / det
        X = np.stack([r, np.ones_like(r)], axis=1)
        XtX_inv = np.array([[n, -s_r], [-s_r, s_rr]]) / det
        var_d = observation_noise(self._sigma_o, idx, obs.num_keypoints) / o**4
        cov = XtX_inv @ (X.T @ (var_d[:, None] * X)) @ XtX_inv
        return self._commit(np.array([a, b]), cov, idx.size)


def oracle_estimate(
    depth_rel: np.ndarray,
    depth_gt_m: np.ndarray,
    *,
    regressor: str = "poly2",
    mask: np.ndarray | None = None,
    max_samples: int = 20000,
    seed: int = 0,
) -> BetaEstimate:
    """The best β of a family for one frame, fitted to ground-truth depth (an upper bound).

    Args:
        depth_rel: (H, W) relative depth map.
        depth_gt_m: (H, W) ground-truth metric depth (inf / NaN / <= 0 where unknown).
        regressor: family to fit.
        mask: optional (H, W) bool of the pixels to use (e.g. the workspace).
        max_samples: a seeded random subset of at most this many pixels is fitted (speed).
        seed: seed of that subset.

    Returns:
        β and its covariance σ̂² (JᵀJ)⁻¹ from the fit's residual variance.

    Raises:
        ValueError: shapes differ or too few usable pixels.
    """
    rel = np.asarray(depth_rel, dtype=np.float64)
    gt = np.asarray(depth_gt_m, dtype=np.float64)
    if rel.shape != gt.shape or (mask is not None and np.shape(mask) != rel.shape):
        raise ValueError(f"depth_rel {rel.shape}, depth_gt_m {gt.shape} and mask must have the same shape")
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(rel) & np.isfinite(gt) & (gt > 0)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    idx = np.flatnonzero(ok)
    if idx.size > max_samples:
        idx = np.random.default_rng(seed).choice(idx, max_samples, replace=False)
    reg = get_regressor(regressor)
    r, z = rel.ravel()[idx], gt.ravel()[idx]
    beta = reg.fit(r, z)
    J = reg.jacobian(r, beta)
    res = reg.apply(r, beta) - z
    keep = np.isfinite(res) & np.all(np.isfinite(J), axis=1)
    dof = max(int(keep.sum()) - reg.num_params, 1)
    s2 = float(res[keep] @ res[keep]) / dof
    cov = max(s2, 1e-12) * np.linalg.pinv(J[keep].T @ J[keep])
    return BetaEstimate(mean=beta, cov=0.5 * (cov + cov.T), family=reg.name, num_used=int(keep.sum()))
