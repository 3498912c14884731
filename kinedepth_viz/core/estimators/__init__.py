"""Online estimators of the regressor parameters β (paper section "Online Estimation").

``make_estimator(name, **config)`` builds one by name; every keyword is a field of that estimator's
frozen config dataclass (defaults: the paper's values):

| name | class | config | β family |
| --- | --- | --- | --- |
| ``"kf"`` | ``KalmanEstimator`` | ``KalmanConfig`` | ``regressor=`` (poly2) |
| ``"lstm"`` | ``LstmEstimator`` | ``LstmConfig`` | ``regressor=`` (poly2) |
| ``"hybrid"`` | ``HybridEstimator`` | ``HybridConfig`` | ``regressor=`` (poly2) |
| ``"lsq"`` | ``LsqEstimator`` | ``LsqConfig`` | ``regressor=`` (poly2) |
| ``"affine"`` | ``AffineEstimator`` | ``AffineConfig`` | inverse_affine |
| ``"kf_disparity"`` | ``DisparityKalmanEstimator`` | ``DisparityKalmanConfig`` | inverse_affine |
"""

from __future__ import annotations

import dataclasses
from typing import Any

from .base import CovarianceLike as CovarianceLike
from .base import Estimator as Estimator
from .base import as_covariance as as_covariance
from .baselines import AffineConfig as AffineConfig
from .baselines import AffineEstimator as AffineEstimator
from .baselines import LsqConfig as LsqConfig
from .baselines import LsqEstimator as LsqEstimator
from .baselines import oracle_estimate as oracle_estimate
from .hybrid import HybridConfig as HybridConfig
from .hybrid import HybridEstimator as HybridEstimator
from .kalman import DisparityKalmanConfig as DisparityKalmanConfig
from .kalman import DisparityKalmanEstimator as DisparityKalmanEstimator
from .kalman import KalmanConfig as KalmanConfig
from .kalman import KalmanEstimator as KalmanEstimator
from .kalman import kalman_update as kalman_update
from .lstm import LstmConfig as LstmConfig
from .lstm import LstmEstimator as LstmEstimator

ESTIMATORS: dict[str, tuple[type, type]] = {
    "kf": (KalmanEstimator, KalmanConfig),
    "lstm": (LstmEstimator, LstmConfig),
    "hybrid": (HybridEstimator, HybridConfig),
    "lsq": (LsqEstimator, LsqConfig),
    "affine": (AffineEstimator, AffineConfig),
    "kf_disparity": (DisparityKalmanEstimator, DisparityKalmanConfig),
}
"""Estimator name -> (class, config dataclass)."""


def make_estimator(name: str, config: Any = None, **overrides: Any) -> Estimator:
    """Build the estimator ``name`` from its config (or the defaults) with keyword overrides.

    Args:
        name: one of ``ESTIMATORS`` ("kf", "lstm", "hybrid", "lsq", "affine", "kf_disparity").
        config: optional config dataclass instance of that estimator to start from.
        **overrides: config fields, e.g. ``sigma0=1.0, sigma_t=0.5, sigma_o=0.03``.

    Raises:
        ValueError: unknown name, unknown config field, or an invalid value.
    """
    try:
        cls, config_cls = ESTIMATORS[name]
    except KeyError:
        raise ValueError(f"unknown estimator {name!r}; valid: {', '.join(ESTIMATORS)}") from None
    fields = [f.name for f in dataclasses.fields(config_cls)]
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"estimator {name!r} has no option {', '.join(unknown)}; valid: {', '.join(fields)}")
    if config is None:
        config = config_cls(**overrides)
    elif isinstance(config, config_cls):
        config = dataclasses.replace(config, **overrides)
    else:
        raise ValueError(f"config for {name!r} must be a {config_cls.__name__}, got {type(config).__name__}")
    return cls(config)


__all__ = [
    "ESTIMATORS",
    "AffineConfig",
    "AffineEstimator",
    "CovarianceLike",
    "DisparityKalmanConfig",
    "DisparityKalmanEstimator",
    "Estimator",
    "HybridConfig",
    "HybridEstimator",
    "KalmanConfig",
    "KalmanEstimator",
    "LsqConfig",
    "LsqEstimator",
    "LstmConfig",
    "LstmEstimator",
    "as_covariance",
    "kalman_update",
    "make_estimator",
    "oracle_estimate",
]
