"""Hybrid estimator: the LSTM as the Kalman filter's learned motion model (paper section "Hybrid").

Per frame (Algorithm 1 with "Hybrid"):

1. The LSTM is trained online exactly as in ``LstmEstimator`` (τ steps on this frame) and gives
   β^LSTM_t = MLP(h_t).
2. Prior (motion model β_t ~ N(MLP(h_t), Σt)): mean β^LSTM_t; covariance
   - ``prior_cov="sigma_t"`` (default, the paper's equation): Σt;
   - ``prior_cov="propagate"``: P_{t-1} + Σt, the previous posterior's uncertainty carried on
     (a standard KF predict whose mean is replaced by the LSTM's).
3. Kalman update with o^i_t ~ N(H(r^i) β_t, Σo) on the valid keypoints (Joseph form) -> posterior.

As in the paper's Algorithm 1, the LSTM has trained on o_t before the update uses o_t again, so the
prior is not independent of the measurement; with the paper's Σt = 0.5 I and Σo = 0.03 the update
is dominated by the keypoints, and the LSTM acts as a regularising prior.
With no usable keypoint the LSTM is not trained and the filter predicts only: mean = last posterior
mean, covariance = last posterior + Σt.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from ..types import BetaEstimate, Observation
from .base import (
    CovarianceLike,
    as_covariance,
    check_observation_noise,
    observation_noise,
    usable_keypoints,
    weighted_noise,
)
from .kalman import kalman_update
from .lstm import LstmConfig, LstmEstimator


@dataclasses.dataclass(frozen=True)
class HybridConfig(LstmConfig):
    """Configuration of ``HybridEstimator``: every LSTM field plus the filter's."""

    sigma_t: CovarianceLike = 0.5
    """Σt, covariance of the learned motion model β_t ~ N(MLP(h_t), Σt). Paper: 0.5 I; must be ≻ 0
    with ``prior_cov="sigma_t"``."""
    sigma_o_kf: CovarianceLike | None = None
    """Σo (m²) of the Kalman update, scalar, (M,) or (M, M); None: ``sigma_o`` (paper: 0.03)."""
    prior_cov: Literal["sigma_t", "propagate"] = "sigma_t"
    """How the prior covariance is formed (see the module docstring)."""


class HybridEstimator:
    """LSTM prediction as the prior mean, Kalman update with the keypoints."""

    def __init__(self, config: HybridConfig | None = None) -> None:
        self.config = config if config is not None else HybridConfig()
        if self.config.prior_cov not in ("sigma_t", "propagate"):
            raise ValueError(f"prior_cov must be 'sigma_t' or 'propagate', got {self.config.prior_cov!r}")
        self.lstm = LstmEstimator(self.config)
        self.regressor = self.lstm.regressor
        self.family = self.lstm.family
        p = self.regressor.num_params
        self._Q = as_covariance(self.config.sigma_t, p, "sigma_t", allow_singular=self.config.prior_cov == "propagate")
        kf_noise = self.config.sigma_o_kf
        self._sigma_o = (
            check_observation_noise(self.config.sigma_o)
            if kf_noise is None
            else check_observation_noise(kf_noise, "sigma_o_kf")
        )
        self._P0 = as_covariance(self.config.sigma0, p, "sigma0")
        self.reset()

    def reset(self) -> None:
        """Fresh LSTM; posterior ← (β0, Σ0)."""
        self.lstm.reset()
        self._x = self.lstm.initial_beta
        self._P = self._P0.copy()

    def step(self, obs: Observation) -> BetaEstimate:
        """LSTM training and prediction, then the Kalman update (Algorithm 1, lines 16-24)."""
        with np.errstate(over="ignore", invalid="ignore"):
            design = self.regressor.design(obs.rel)
        idx = usable_keypoints(obs, design)
        R = observation_noise(self._sigma_o, idx, obs.num_keypoints)  # raises on a bad Σo before any change
        R = weighted_noise(R, obs, idx)
        out = self.lstm.train_step(obs) if idx.size else None
        if out is None:
            self._P = self._P + self._Q
            return BetaEstimate(mean=self._x.copy(), cov=self._P.copy(), family=self.family, num_used=0)
        prior_mean = out[0].mean
        prior_cov = self._Q if self.config.prior_cov == "sigma_t" else self._P + self._Q
        upd = kalman_update(prior_mean, prior_cov, obs.depth_m[idx], design[idx], R)
        if upd is None:
            self._x, self._P = prior_mean.copy(), prior_cov.copy()
            return BetaEstimate(mean=self._x.copy(), cov=self._P.copy(), family=self.family, num_used=0)
        self._x, self._P, nis = upd
        return BetaEstimate(
            mean=self._x.copy(), cov=self._P.copy(), family=self.family, nis=nis, num_used=int(idx.size)
        )
