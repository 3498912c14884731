"""Regressor families linear in β, fitted by linear least squares: poly2 (the paper's), linear, log."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .base import Regressor, clean_samples


class _LinearRegressor(Regressor):
    is_linear = True

    def _basis(self, r: np.ndarray) -> list[np.ndarray]:
        raise NotImplementedError

    def design(self, rel: npt.ArrayLike) -> np.ndarray:
        r = np.asarray(rel, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack(self._basis(r), axis=-1)

    def apply(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        return self.design(rel) @ self._beta(beta)

    def jacobian(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        self._beta(beta)
        return self.design(rel)

    def fit(self, rel: npt.ArrayLike, depth_m: npt.ArrayLike) -> np.ndarray:
        r, z = clean_samples(rel, depth_m, self.num_params)
        h = self.design(r)
        keep = np.all(np.isfinite(h), axis=1)
        if keep.sum() < self.num_params:
            raise ValueError(f"{self.name}: fewer than {self.num_params} samples where the family is defined")
        beta, *_ = np.linalg.lstsq(h[keep], z[keep], rcond=None)
        return beta


class _PolynomialRegressor(_LinearRegressor):
    """Z = Σ_j β_j r^(d - j): β in descending powers, as ``numpy.polyval``."""

    degree: int = 0

    def _basis(self, r: np.ndarray) -> list[np.ndarray]:
        return [r**k if k else np.ones_like(r) for k in range(self.degree, -1, -1)]

    def apply(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        # Horner's scheme, no (N, P) design matrix: the per-pixel map is the hot path.
        b = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        out = np.full(r.shape, b[0])
        for coef in b[1:]:
            out *= r
            out += coef
        return out


class Poly2Regressor(_PolynomialRegressor):
    """Z = β2 r² + β1 r + β0 (paper eq. depth_regressor), β = [β2, β1, β0]."""

    name = "poly2"
    num_params = 3
    param_names = ("beta2", "beta1", "beta0")
    degree = 2

    @property
    def default_beta(self) -> np.ndarray:
        return np.array([0.0, 1.0, 0.0])


class LinearRegressor(_PolynomialRegressor):
    """Z = β1 r + β0, β = [β1, β0]."""

    name = "linear"
    num_params = 2
    param_names = ("beta1", "beta0")
    degree = 1

    @property
    def default_beta(self) -> np.ndarray:
        return np.array([1.0, 0.0])


class LogRegressor(_LinearRegressor):
    """Z = a ln(r) + b, β = [a, b]; undefined (NaN) for r <= 0."""

    name = "log"
    num_params = 2
    param_names = ("a", "b")

    @property
    def default_beta(self) -> np.ndarray:
        return np.array([1.0, 1.0])

    def _basis(self, r: np.ndarray) -> list[np.ndarray]:
        return [np.where(r > 0, np.log(np.where(r > 0, r, 1.0)), np.nan), np.ones_like(r)]
