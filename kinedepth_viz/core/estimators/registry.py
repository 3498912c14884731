"""The estimators by name: ``ESTIMATORS`` and ``make_estimator(name, **config)``."""

from __future__ import annotations

import dataclasses
from typing import Any

from .base import Estimator
from .baselines import AffineConfig, AffineEstimator, LsqConfig, LsqEstimator
from .hybrid import HybridConfig, HybridEstimator
from .kalman import DisparityKalmanConfig, DisparityKalmanEstimator, KalmanConfig, KalmanEstimator
from .lstm import LstmConfig, LstmEstimator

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
