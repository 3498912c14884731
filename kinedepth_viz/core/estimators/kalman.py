"""Kalman filters on β (paper section "Kalman Filter", Algorithm 1).

``KalmanEstimator``: the paper's filter. State β (P,), initial N(β0, Σ0), motion model
β_t ~ N(β_{t-1}, Σt) (F = I, Q = Σt), observation o^i_t ~ N(H(r^i) β_t, Σo) with H the
regressor's design rows ([r², r, 1] for poly2, eq. observation_model).

``DisparityKalmanEstimator``: the same filter on (a, b) of Z = 1 / (a r + b), observing 1/o^i
= a r^i + b with the noise propagated from depth to disparity, var(1/o) ≈ Σo / o⁴. Options (all off
by default): a relative noise model var(1/o) = σ_rel / o² + floor² (the depth model's error is
relative in disparity), a per-keypoint innovation gate or Huber weights (thin links, edges), a jump
test on the median normalised innovation that inflates P (the depth model's scale/shift jumps), and
a common log-scale walk P += q β βᵀ (flicker scales a and b together).

The model (x, P, F, Q) lives in a filterpy ``KalmanFilter`` and its ``predict`` is used as is. The
update is our own numpy code (``kalman_update``): filterpy's ``update`` inverts S explicitly, does
not symmetrise P and deep-copies z each call; ours uses a Cholesky solve, the Joseph form and a
symmetrisation, and gives the same numbers (tested against filterpy). The number of keypoints
may change per frame: H and R are rebuilt for that frame's valid keypoints; none -> predict only.
A scalar or diagonal Σo gives R as its (n,) variances, and the update then works in the P x P
information form (Woodbury), never building the n x n innovation covariance S.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np
from filterpy.kalman import KalmanFilter

from ..regressors.registry import get_regressor
from ..types import BetaEstimate, Observation
from .base import (
    CovarianceLike,
    as_covariance,
    check_observation_noise,
    noise_solve,
    observation_noise,
    usable_keypoints,
    weighted_noise,
)


def kalman_update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """One Kalman update in Joseph form. Returns (x, P, NIS), or None if it is not finite.

    Args:
        x: (P,) prior mean. P: (P, P) prior covariance.
        z: (n,) measurements. H: (n, P) observation rows.
        R: measurement noise, (n, n), or (n,) variances of a diagonal R (no n x n matrix is built).
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _update(x, P, z, H, R) if R.ndim == 2 else _update_diagonal(x, P, z, H, R)


def _update(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float] | None:
    y = z - H @ x
    PHt = P @ H.T
    S = H @ PHt + R
    if not np.all(np.isfinite(S)):
        return None
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None
    # K = P Hᵀ S⁻¹ from two triangular solves with S = L Lᵀ (no explicit inverse).
    Linv_HP = np.linalg.solve(L, PHt.T)
    K = np.linalg.solve(L.T, Linv_HP).T
    w = np.linalg.solve(L, y)
    nis = float(w @ w)
    x_new = x + K @ y
    I_KH = np.eye(x.shape[0]) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    P_new = 0.5 * (P_new + P_new.T)
    if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(P_new)) and np.isfinite(nis)):
        return None
    return x_new, P_new, nis


def _update_diagonal(
    x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """``_update`` for R = diag(r) with only P x P and n x P arrays (the same numbers to rounding).

    The gain K = P Hᵀ S⁻¹ equals P⁺ Hᵀ R⁻¹ with P⁺ = (P⁻¹ + Hᵀ R⁻¹ H)⁻¹ = (I + P Hᵀ R⁻¹ H)⁻¹ P
    (Woodbury), and S⁻¹ y = R⁻¹ (y - H K y), so the NIS is yᵀ R⁻¹ (y - H K y).
    """
    if not (np.all(np.isfinite(r)) and np.all(r > 0)):
        return None
    y = z - H @ x
    Rinv_H = noise_solve(r, H)  # (n, P)
    p = x.shape[0]
    try:
        P_post = np.linalg.solve(np.eye(p) + P @ (H.T @ Rinv_H), P)
    except np.linalg.LinAlgError:
        return None
    K = P_post @ Rinv_H.T  # (P, n)
    dx = K @ y
    nis = float(noise_solve(r, y) @ (y - H @ dx))
    I_KH = np.eye(p) - K @ H
    P_new = I_KH @ P @ I_KH.T + (K * r) @ K.T  # Joseph form, K R Kᵀ with R diagonal
    P_new = 0.5 * (P_new + P_new.T)
    x_new = x + dx
    if not (np.all(np.isfinite(x_new)) and np.all(np.isfinite(P_new)) and np.isfinite(nis)):
        return None
    return x_new, P_new, nis


@dataclasses.dataclass(frozen=True)
class KalmanConfig:
    """Configuration of ``KalmanEstimator`` (defaults: the paper's "Implementation details")."""

    sigma0: CovarianceLike = 1.0
    """Σ0, initial covariance of β: scalar (times I), (P,) diagonal or (P, P). Paper: I."""
    sigma_t: CovarianceLike = 0.5
    """Σt, motion model covariance per frame (Q); may be 0 (constant β). Paper: 0.5 I."""
    sigma_o: CovarianceLike = 0.03
    """Σo, observation variance (m²) per keypoint: scalar, (M,) or (M, M). Paper: 0.03 I."""
    beta0: tuple[float, ...] | None = None
    """Initial mean of β; None: the regressor's default ([0, 1, 0] for poly2, as in the paper)."""
    regressor: str = "poly2"
    """Regressor family; must be linear in β (poly2, linear, log)."""


class KalmanEstimator:
    """The paper's Kalman filter on β (predict with Σt, update with every valid keypoint)."""

    def __init__(self, config: KalmanConfig | None = None) -> None:
        self.config = config if config is not None else KalmanConfig()
        self.regressor = get_regressor(self.config.regressor)
        self.family = self.regressor.name
        self._check_regressor()
        p = self.regressor.num_params
        self._beta0 = self._initial_mean()
        self._P0 = as_covariance(self.config.sigma0, p, "sigma0")
        self._Q = as_covariance(self.config.sigma_t, p, "sigma_t", allow_singular=True)
        self._sigma_o = check_observation_noise(self.config.sigma_o)
        self.kf = KalmanFilter(dim_x=p, dim_z=1)
        self.reset()

    def _check_regressor(self) -> None:
        if not self.regressor.is_linear:
            raise ValueError(
                f"the Kalman filter needs a regressor linear in beta; {self.regressor.name!r} is not "
                "(use 'poly2', 'linear', 'log', or the 'kf_disparity' estimator for inverse_affine)"
            )

    def _initial_mean(self) -> np.ndarray:
        p = self.regressor.num_params
        beta0 = self.regressor.default_beta if self.config.beta0 is None else np.asarray(self.config.beta0, float)
        if beta0.shape != (p,) or not np.all(np.isfinite(beta0)):
            raise ValueError(f"beta0 must be {p} finite numbers, got {self.config.beta0!r}")
        return beta0

    def reset(self) -> None:
        """β ← β0, P ← Σ0 (Algorithm 1, line 2)."""
        p = self.regressor.num_params
        self.kf.x = self._beta0.reshape(p, 1).copy()
        self.kf.P = self._P0.copy()
        self.kf.F = np.eye(p)
        self.kf.Q = self._Q.copy()
        self._x = self._beta0.copy()  # 1-D mirror of kf.x for the fast update path

    @property
    def beta(self) -> np.ndarray:
        """(P,) current mean of β."""
        return self._x.copy()

    @property
    def beta_cov(self) -> np.ndarray:
        """(P, P) current covariance of β."""
        return np.array(self.kf.P, dtype=np.float64)

    def set_state(self, mean: np.ndarray, cov: np.ndarray) -> None:
        """Replace β and P (e.g. when its coordinates change: ``anchored.AnchoredEstimator``)."""
        p = self.regressor.num_params
        x, P = np.asarray(mean, dtype=np.float64), np.asarray(cov, dtype=np.float64)
        if x.shape != (p,) or P.shape != (p, p) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
            raise ValueError(f"set_state: need finite ({p},) mean and ({p}, {p}) covariance")
        self._x = x.copy()
        self.kf.x = x.reshape(p, 1).copy()
        self.kf.P = 0.5 * (P + P.T)

    def _measurement(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z (n,), H (n, P), R (n,) variances or (n, n)) for this frame's usable keypoints."""
        with np.errstate(over="ignore", invalid="ignore"):
            design = self.regressor.design(obs.rel)
        idx = usable_keypoints(obs, design)
        R = weighted_noise(observation_noise(self._sigma_o, idx, obs.num_keypoints), obs, idx)
        return obs.depth_m[idx], design[idx], R

    def predict(self) -> None:
        """β_t ~ N(β_{t-1}, Σt) (filterpy's predict with F = I, Q = Σt)."""
        self.kf.predict()
        self._x = self.kf.x.ravel().copy()

    def update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> float | None:
        """Kalman update with n measurements; returns the NIS, or None if skipped (n = 0 or not finite)."""
        if z.shape[0] == 0:
            return None
        out = kalman_update(self._x, self.kf.P, z, H, R)
        if out is None:
            return None  # a numerically bad update never replaces the state
        self._x, self.kf.P, nis = out
        self.kf.x = self._x.reshape(-1, 1).copy()
        return nis

    def step(self, obs: Observation) -> BetaEstimate:
        """Predict, then update with the frame's valid keypoints (Algorithm 1, lines 14-15, 23-24)."""
        z, H, R = self._measurement(obs)  # before predicting: a bad input raises with the state untouched
        self.predict()
        nis = self.update(z, H, R)
        return BetaEstimate(
            mean=self.beta, cov=self.beta_cov, family=self.family, nis=nis, num_used=0 if nis is None else z.shape[0]
        )


@dataclasses.dataclass(frozen=True)
class DisparityKalmanConfig:
    """Configuration of ``DisparityKalmanEstimator`` (β = [a, b] of Z = 1 / (a r + b))."""

    sigma0: CovarianceLike = 1.0
    """Σ0 of (a, b): scalar, (2,) or (2, 2)."""
    sigma_t: CovarianceLike = 0.5
    """Σt of (a, b) per frame; may be 0. Default: the paper's value for the depth-space filter."""
    sigma_o: CovarianceLike = 0.03
    """Σo in depth (m²), scalar or (M,), propagated to disparity as Σo / o⁴ (delta method)."""
    beta0: tuple[float, ...] | None = None
    """Initial (a, b); None: [1, 0] (Z = 1 / r)."""
    noise_model: Literal["depth", "relative"] = "depth"
    """``depth``: var(1/o) = Σo / o⁴ (depth noise propagated). ``relative``: the depth model's error
    is relative in disparity, var(1/o) = (σ_rel / o)² + floor² with σ_rel² = ``sigma_rel``."""
    sigma_rel: float = 0.0025
    """``relative`` model: σ_rel² (variance of the relative disparity error; 0.0025 = 5 %)."""
    disparity_floor: float = 0.0
    """``relative`` model: std (1/m) added in quadrature, a floor for far keypoints."""
    gate: float | None = None
    """Per-keypoint innovation gate on d² = y_i² / S_ii (chi-square, 1 dof): keypoints above it are
    dropped from the update (thin links, edges where the depth model fails). None: no gate."""
    huber: float | None = None
    """Huber weighting instead of a hard gate: R_ii *= max(1, |y_i| / (k √S_ii)), k = this. None: off."""
    jump_gate: float | None = None
    """Jump detection (adaptive Q): if the median d² of the frame's keypoints exceeds this, the depth
    model's scale/shift jumped; P += ``jump_cov`` before gating. None: off."""
    jump_cov: CovarianceLike = 0.01
    """Covariance added to P of (a, b) on a detected jump: scalar, (2,) or (2, 2)."""
    jump_min_keypoints: int = 3
    """Fewest usable keypoints for the jump test (a median of one or two is an outlier test)."""
    scale_walk: float = 0.0
    """Variance per frame of a random walk of log scale common to (a, b): P += q β βᵀ on predict.
    A depth model's flicker scales all disparities at once (mde.md); this direction is well observed,
    so it may move fast while Σt keeps the poorly observed shift slow. 0: off."""


class DisparityKalmanEstimator(KalmanEstimator):
    """Kalman filter on (a, b) with observations 1/o^i = a r^i + b, var(1/o^i) ≈ Σo / (o^i)⁴."""

    def __init__(self, config: DisparityKalmanConfig | None = None) -> None:
        cfg = config if config is not None else DisparityKalmanConfig()
        arr = np.asarray(cfg.sigma_o, dtype=np.float64)
        if arr.ndim > 1:
            raise ValueError("kf_disparity: sigma_o must be a scalar or an (M,) per-keypoint variance")
        if cfg.noise_model not in ("depth", "relative"):
            raise ValueError(f"kf_disparity: noise_model must be 'depth' or 'relative', got {cfg.noise_model!r}")
        if not (cfg.sigma_rel > 0 and cfg.disparity_floor >= 0 and np.isfinite(cfg.disparity_floor)):
            raise ValueError("kf_disparity: need sigma_rel > 0 and disparity_floor >= 0")
        for name in ("gate", "huber", "jump_gate"):
            v = getattr(cfg, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ValueError(f"kf_disparity: {name} must be None or > 0, got {v!r}")
        if not (np.isfinite(cfg.scale_walk) and cfg.scale_walk >= 0):
            raise ValueError(f"kf_disparity: scale_walk must be >= 0, got {cfg.scale_walk!r}")
        if cfg.jump_min_keypoints < 1:
            raise ValueError("kf_disparity: jump_min_keypoints must be >= 1")
        self.disparity_config = cfg
        self._jump_Q = as_covariance(cfg.jump_cov, 2, "jump_cov", allow_singular=True)
        super().__init__(
            KalmanConfig(
                sigma0=cfg.sigma0, sigma_t=cfg.sigma_t, sigma_o=cfg.sigma_o, beta0=cfg.beta0, regressor="inverse_affine"
            )
        )
        self.config = cfg

    def reset(self) -> None:
        """β ← β0, P ← Σ0, and the jump and rejection counters to 0."""
        super().reset()
        self.num_jumps = 0
        """Frames on which a jump was detected (``jump_gate``)."""
        self.num_rejected = 0
        """Keypoint observations dropped by the gate so far."""

    def _check_regressor(self) -> None:
        pass  # linear in disparity space, which is where this filter works

    def _measurement(self, obs: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        design = self.regressor.disparity_design(obs.rel)
        idx = usable_keypoints(obs, design)
        o = obs.depth_m[idx]
        with np.errstate(over="ignore", divide="ignore"):
            if self.config.noise_model == "relative":
                # r = s d + t with a relative error in d: δ(1/o) = a δr ≈ σ_rel · (1/o)
                var = self.config.sigma_rel / o**2 + self.config.disparity_floor**2
            else:
                var = observation_noise(self._sigma_o, idx, obs.num_keypoints) / o**4
        return 1.0 / o, design[idx], weighted_noise(var, obs, idx)

    def predict(self) -> None:
        """β_t ~ N(β_{t-1}, Σt + q β βᵀ): Σt plus the common log-scale walk (``scale_walk``)."""
        super().predict()
        if self.config.scale_walk > 0:
            self.kf.P = self.kf.P + self.config.scale_walk * np.outer(self._x, self._x)

    def _robust(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Jump test (inflates P), then the per-keypoint gate or Huber weights on the predicted innovations."""
        cfg = self.config
        if z.shape[0] == 0 or (cfg.gate is None and cfg.huber is None and cfg.jump_gate is None):
            return z, H, R

        def d2() -> np.ndarray:
            y = z - H @ self._x
            s = np.einsum("ij,jk,ik->i", H, self.kf.P, H) + R  # R: the (n,) variances
            return y * y / s

        e2 = d2()
        if cfg.jump_gate is not None and z.shape[0] >= cfg.jump_min_keypoints and np.median(e2) > cfg.jump_gate:
            # most keypoints disagree with the prediction at once: the depth model's scale/shift
            # jumped (mde.md), not a few bad pixels; widen P so the update re-acquires β
            self.kf.P = self.kf.P + self._jump_Q
            self.num_jumps += 1
            e2 = d2()
        if cfg.huber is not None:
            w = np.maximum(1.0, np.sqrt(e2) / cfg.huber)
            return z, H, R * w * w
        if cfg.gate is not None:
            keep = e2 <= cfg.gate
            self.num_rejected += int((~keep).sum())
            return z[keep], H[keep], R[keep]
        return z, H, R

    def step(self, obs: Observation) -> BetaEstimate:
        """Predict, detect a jump, gate the keypoints, then update with the ones kept."""
        z, H, R = self._measurement(obs)
        self.predict()
        z, H, R = self._robust(z, H, R)
        nis = self.update(z, H, R)
        return BetaEstimate(
            mean=self.beta, cov=self.beta_cov, family=self.family, nis=nis, num_used=0 if nis is None else z.shape[0]
        )
