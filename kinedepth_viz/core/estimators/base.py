"""The estimator protocol and the input checks shared by every estimator of β.

An estimator turns one frame's ``Observation`` (relative depth r(γ^i) and kinematic metric depth
o^i at M keypoints) into a ``BetaEstimate`` (mean and covariance of the regressor parameters β).
Only the entries ``Observation.valid`` marks enter an estimator; the rest never touch its state.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from ..limits import check_variance
from ..types import BetaEstimate, Observation

CovarianceLike = float | Sequence[float] | Sequence[Sequence[float]] | np.ndarray
"""A covariance given as a scalar (times identity), a (P,) diagonal or a full (P, P) matrix."""


@runtime_checkable
class Estimator(Protocol):
    """Online estimator of β: ``reset()`` once, then ``step(obs)`` per frame."""

    family: str
    """Name of the regressor family of the β it estimates (see ``core.regressors.registry.get_regressor``)."""

    def reset(self) -> None:
        """Return to the initial state (Algorithm 1, lines 1-6)."""

    def step(self, obs: Observation) -> BetaEstimate:
        """Consume one frame's observation and return the estimate after it."""


def as_covariance(value: CovarianceLike, dim: int, name: str, *, allow_singular: bool = False) -> np.ndarray:
    """A validated (dim, dim) covariance from a scalar, a (dim,) diagonal or a (dim, dim) matrix.

    Args:
        value: the variance(s); a scalar means ``value * I``.
        dim: matrix size.
        name: used in error messages (e.g. ``"sigma_t"``).
        allow_singular: accept positive semi-definite (e.g. Σt = 0: a constant β).

    Raises:
        ValueError: wrong shape, non-finite, an entry beyond ``limits.MAX_VARIANCE``, asymmetric, or not
            positive (semi-)definite.
    """
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        mat = float(arr) * np.eye(dim)
    elif arr.shape == (dim,):
        mat = np.diag(arr)
    elif arr.shape == (dim, dim):
        mat = arr.copy()
    else:
        raise ValueError(f"{name} must be a scalar, ({dim},) diagonal or ({dim}, {dim}) matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(mat)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    check_variance(mat, name)
    if not np.allclose(mat, mat.T, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    mat = 0.5 * (mat + mat.T)
    eig_min = float(np.linalg.eigvalsh(mat).min()) if dim else 0.0
    scale = max(1.0, float(np.abs(mat).max()))
    if allow_singular:
        if eig_min < -1e-12 * scale:
            raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {eig_min:.3g})")
    elif eig_min <= 0.0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {eig_min:.3g})")
    return mat


def check_observation_noise(value: CovarianceLike, name: str = "sigma_o") -> np.ndarray:
    """Validate Σo given as a scalar variance, an (M,) per-keypoint variance or an (M, M) matrix."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim > 2 or (arr.ndim == 2 and arr.shape[0] != arr.shape[1]):
        raise ValueError(f"{name} must be a scalar, (M,) or (M, M), got shape {arr.shape}")
    if arr.ndim == 2:
        as_covariance(arr, arr.shape[0], name)
    else:
        if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        check_variance(arr, name)
    return arr


def observation_noise(sigma_o: np.ndarray, index: np.ndarray, num_keypoints: int) -> np.ndarray:
    """R for the keypoints ``index`` (of M) from a validated Σo: the (n,) variances when Σo is a scalar
    or an (M,) diagonal (R = diag of them; never an n x n matrix), the (n, n) block of a full Σo."""
    if sigma_o.ndim == 0:
        return np.full(index.size, float(sigma_o))
    if sigma_o.shape[0] != num_keypoints:
        raise ValueError(f"sigma_o has {sigma_o.shape[0]} keypoints but the observation has {num_keypoints}")
    if sigma_o.ndim == 1:
        return sigma_o[index]
    return sigma_o[np.ix_(index, index)]


def weighted_noise(R: np.ndarray, obs: Observation, index: np.ndarray) -> np.ndarray:
    """R of the keypoints ``index`` with their ``Observation.weight``: (n,) variances R_i / w_i; for an (n, n) R
    the same diagonal, R + diag(R_ii (1/w_i - 1)), the added noise independent, so a weight near 0 removes the
    keypoint (scaling rows and columns instead would keep its correlations, and what it tells about the other
    keypoints' correlated errors). Without weights R itself is returned (the same object, bit for bit)."""
    if obs.weight is None:
        return R
    w = obs.weight[index]
    if R.ndim == 1:
        return R / w
    return R + np.diag(np.diag(R) * (1.0 / w - 1.0))


def noise_solve(R: np.ndarray, A: np.ndarray) -> np.ndarray:
    """R⁻¹ A for R given as (n,) variances (a diagonal) or an (n, n) matrix; A is (n,) or (n, k)."""
    if R.ndim == 1:
        return A / (R if A.ndim == 1 else R[:, None])
    return np.linalg.solve(R, A)


def usable_keypoints(obs: Observation, design: npt.ArrayLike | None = None) -> np.ndarray:
    """Indices of the keypoints that may enter an update: ``obs.valid`` and, if given, finite rows.

    Args:
        obs: the observation.
        design: optional (M, P) rows H(r) whose non-finite rows (e.g. r² overflow) are excluded.
    """
    if not isinstance(obs, Observation):
        raise TypeError(f"expected an Observation, got {type(obs).__name__}")
    ok = obs.valid.copy()
    if design is not None:
        ok &= np.all(np.isfinite(np.asarray(design)), axis=-1)
    return np.flatnonzero(ok)
