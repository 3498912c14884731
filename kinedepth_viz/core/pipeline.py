"""One frame of the estimation core: observation -> estimator -> metric depth map and its σ map.

``metric_depth`` applies an estimate of β to a relative depth map (paper eq. depth_regressor) and
propagates its covariance P to a per-pixel standard deviation:

- families linear in β: σ²(u, v) = h P hᵀ with h = H(r(u, v)); for the polynomials this is itself
  a polynomial in r (degree 2d, coefficients from P) evaluated by Horner's scheme, so no (HW, P)
  matrix is built;
- ``inverse_affine`` (Z = 1 / (a r + b)): delta method, σ² = Z⁴ (P_aa r² + 2 P_ab r + P_bb);
- other families: σ² = J P Jᵀ with J = dZ/dβ from ``Regressor.jacobian``.

``DepthPipeline`` chains an estimator and the map step, applying the same documented relative
depth transform (``core.regressors.base.RelTransform``) to the keypoint samples and to the map.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from .estimators.base import Estimator
from .regressors.base import Regressor, RelStats, RelTransform, transform_rel
from .regressors.registry import get_regressor
from .types import BetaEstimate, Observation


def _polyval_inplace(coeffs: np.ndarray, r: np.ndarray) -> np.ndarray:
    out = np.full(r.shape, coeffs[0])
    for c in coeffs[1:]:
        out *= r
        out += c
    return out


def variance_polynomial(cov: npt.ArrayLike, degree: int) -> np.ndarray:
    """Coefficients (descending powers, length 2d + 1) of σ²(r) = h P hᵀ for h = [r^d, ..., r, 1]."""
    P = np.asarray(cov, dtype=np.float64)
    powers = np.arange(degree, -1, -1)
    coeffs = np.zeros(2 * degree + 1)
    for i in range(degree + 1):
        for j in range(degree + 1):
            coeffs[2 * degree - (powers[i] + powers[j])] += P[i, j]
    return coeffs


def depth_variance(rel: npt.ArrayLike, estimate: BetaEstimate, regressor: Regressor) -> np.ndarray:
    """Per-sample variance (m²) of Z = f(r, β) under β ~ N(mean, cov), any shape, float64."""
    r = np.asarray(rel, dtype=np.float64)
    P = estimate.cov
    degree = getattr(regressor, "degree", None)
    if regressor.is_linear and degree is not None:
        var = _polyval_inplace(variance_polynomial(P, degree), r)
    elif regressor.is_linear:
        D = regressor.design(r)
        var = np.einsum("...i,ij,...j->...", D, P, D)
    elif regressor.name == "inverse_affine":
        z = regressor.apply(r, estimate.mean)
        var = _polyval_inplace(np.array([P[0, 0], 2.0 * P[0, 1], P[1, 1]]), r)
        z2 = z * z
        var *= z2 * z2
    else:
        J = regressor.jacobian(r, estimate.mean)
        var = np.einsum("...i,ij,...j->...", J, P, J)
    return np.maximum(var, 0.0, out=var)  # h P hᵀ >= 0; clip rounding below zero (NaN stays NaN)


def metric_depth(
    depth_rel: npt.ArrayLike,
    estimate: BetaEstimate,
    *,
    regressor: str | Regressor | None = None,
    transform: RelTransform = "identity",
    stats: RelStats | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Metric depth and its standard deviation from a relative depth map and an estimate of β.

    Args:
        depth_rel: (H, W) relative depth (disparity-like) from the depth model.
        estimate: the β estimate (its ``family`` picks the regressor unless ``regressor`` is given).
        regressor: regressor family or name; must have ``estimate.mean``'s length.
        transform: the input transform applied to ``depth_rel`` first (must be the one the
            estimator's observations went through).
        stats: for ``"normalize"``: the frame's statistics (None: computed from ``depth_rel``).

    Returns:
        depth_m: (H, W) float32 metric depth (NaN where the family is undefined or r is not finite).
        sigma_m: (H, W) float32 standard deviation of depth_m from the covariance of β.
    """
    arr = np.asarray(depth_rel)
    if arr.ndim != 2:
        raise ValueError(f"depth_rel must be (H, W), got shape {arr.shape}")
    reg = get_regressor(estimate.family if regressor is None else regressor)
    if estimate.mean.shape != (reg.num_params,):
        raise ValueError(
            f"estimate has {estimate.mean.shape[0]} parameters, regressor {reg.name!r} needs {reg.num_params}"
        )
    r = transform_rel(arr, transform, stats=stats)
    with np.errstate(invalid="ignore", over="ignore"):
        depth_m = reg.apply(r, estimate.mean).astype(np.float32)
        sigma_m = np.sqrt(depth_variance(r, estimate, reg)).astype(np.float32)
    return depth_m, sigma_m


@dataclasses.dataclass(frozen=True)
class PipelineResult:
    """What one ``DepthPipeline.step`` produced."""

    estimate: BetaEstimate
    """The estimator's β after this frame."""
    depth_m: np.ndarray
    """(H, W) float32 metric depth (camera z, m)."""
    sigma_m: np.ndarray
    """(H, W) float32 standard deviation of ``depth_m`` from the covariance of β (m)."""


class DepthPipeline:
    """An estimator and the map step: ``step(obs, depth_rel)`` per frame."""

    def __init__(
        self, estimator: Estimator, regressor: str | Regressor | None = None, *, transform: RelTransform = "identity"
    ) -> None:
        """Args:
        estimator: any ``Estimator`` (e.g. from ``make_estimator``).
        regressor: the family of the estimator's β (None: ``estimator.family``); must match it.
        transform: input transform applied to the keypoint samples and to the map alike.
        """
        self.estimator = estimator
        self.regressor = get_regressor(estimator.family if regressor is None else regressor)
        if self.regressor.name != estimator.family:
            raise ValueError(
                f"regressor {self.regressor.name!r} does not match the estimator's family {estimator.family!r}"
            )
        transform_rel(np.ones(1), transform, stats=RelStats(0.0, 1.0))  # validates the name
        self.transform = transform

    def reset(self) -> None:
        """Reset the estimator."""
        self.estimator.reset()

    def step(self, obs: Observation, depth_rel: npt.ArrayLike) -> PipelineResult:
        """Update β with this frame's keypoints, then map the frame's relative depth to metric depth.

        Args:
            obs: the keypoint observation, ``obs.rel`` sampled from ``depth_rel`` (untransformed).
            depth_rel: (H, W) relative depth map of the same frame.
        """
        stats = RelStats.from_map(depth_rel) if self.transform == "normalize" else None
        if self.transform != "identity":
            obs = dataclasses.replace(obs, rel=transform_rel(obs.rel, self.transform, stats=stats))
        estimate = self.estimator.step(obs)
        depth_m, sigma_m = metric_depth(
            depth_rel, estimate, regressor=self.regressor, transform=self.transform, stats=stats
        )
        return PipelineResult(estimate=estimate, depth_m=depth_m, sigma_m=sigma_m)
