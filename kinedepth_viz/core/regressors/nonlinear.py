"""Regressor families non-linear in β, fitted by Levenberg-Marquardt (scipy): power, rational, Gaussian,
and the disparity-affine model Z = 1 / (a r + b) with its closed-form disparity fit."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .base import Regressor, clean_samples


class _NonlinearRegressor(Regressor):
    is_linear = False

    def _initial_guess(self, r: np.ndarray, z: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _extra_starts(self, r: np.ndarray, z: np.ndarray) -> list[np.ndarray]:
        """More starting points for families whose first guess can land in a bad basin."""
        return []

    def fit(self, rel: npt.ArrayLike, depth_m: npt.ArrayLike) -> np.ndarray:
        from scipy.optimize import (
            least_squares,  # scipy only where a nonlinear fit is needed
        )

        r, z = clean_samples(rel, depth_m, self.num_params)
        x0 = self._initial_guess(r, z)
        if not np.all(np.isfinite(x0)):
            x0 = self.default_beta

        def residual(b: np.ndarray) -> np.ndarray:
            res = self.apply(r, b) - z
            return np.where(np.isfinite(res), res, 1e6)  # undefined region: a large, smooth penalty

        def jac(b: np.ndarray) -> np.ndarray:
            j = self.jacobian(r, b)
            return np.where(np.isfinite(j), j, 0.0)

        best = None
        for start in [x0, *self._extra_starts(r, z)]:
            if not np.all(np.isfinite(start)):
                continue
            sol = least_squares(
                residual, start, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000
            )
            if best is None or sol.cost < best.cost:
                best = sol
        return best.x


class PowerRegressor(_NonlinearRegressor):
    """Power law Z = a r^b, β = [a, b]; NaN for r <= 0."""

    name = "power"
    num_params = 2
    param_names = ("a", "b")

    @property
    def default_beta(self) -> np.ndarray:
        return np.array([1.0, 1.0])

    def apply(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        a, b = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return np.where(r > 0, a * np.power(np.where(r > 0, r, 1.0), b), np.nan)

    def jacobian(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        a, b = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            rp = np.where(r > 0, np.where(r > 0, r, 1.0) ** b, np.nan)
            return np.stack([rp, a * rp * np.log(np.where(r > 0, r, 1.0))], axis=-1)

    def _initial_guess(self, r: np.ndarray, z: np.ndarray) -> np.ndarray:
        keep = (r > 0) & (z > 0)
        if keep.sum() < 2:
            return self.default_beta
        slope, intercept = np.polyfit(np.log(r[keep]), np.log(z[keep]), 1)  # ln Z = ln a + b ln r
        return np.array([np.exp(intercept), slope])


class RationalRegressor(_NonlinearRegressor):
    """Rational Z = (a r + b) / (c r + 1), β = [a, b, c]; NaN where c r + 1 = 0."""

    name = "rational"
    num_params = 3
    param_names = ("a", "b", "c")

    @property
    def default_beta(self) -> np.ndarray:
        return np.array([1.0, 0.0, 0.0])

    def apply(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        a, b, c = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        den = c * r + 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den != 0, (a * r + b) / np.where(den != 0, den, 1.0), np.nan)

    def jacobian(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        a, b, c = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        den = c * r + 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(den != 0, 1.0 / np.where(den != 0, den, 1.0), np.nan)
            return np.stack([r * inv, inv, -(a * r + b) * r * inv * inv], axis=-1)

    def _initial_guess(self, r: np.ndarray, z: np.ndarray) -> np.ndarray:
        # Z (c r + 1) = a r + b  <=>  Z = a r + b - c r Z: linear in (a, b, c).
        h = np.stack([r, np.ones_like(r), -r * z], axis=1)
        beta, *_ = np.linalg.lstsq(h, z, rcond=None)
        return beta

    def _extra_starts(self, r: np.ndarray, z: np.ndarray) -> list[np.ndarray]:
        # The linearised guess is biased by noise and can put the pole c r + 1 = 0 inside the data;
        # starting from the best line (c = 0) the fit can only improve on the nested linear model.
        slope, intercept = np.polyfit(r, z, 1)
        return [np.array([slope, intercept, 0.0])]


class GaussianRegressor(_NonlinearRegressor):
    """Gaussian Z = a exp(-(r - b)² / (2 c²)), β = [a, b, c]."""

    name = "gaussian"
    num_params = 3
    param_names = ("a", "b", "c")

    @property
    def default_beta(self) -> np.ndarray:
        return np.array([1.0, 0.0, 1.0])

    def apply(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        a, b, c = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return a * np.exp(-((r - b) ** 2) / (2.0 * c * c))

    def jacobian(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        a, b, c = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            e = np.exp(-((r - b) ** 2) / (2.0 * c * c))
            return np.stack([e, a * e * (r - b) / (c * c), a * e * (r - b) ** 2 / (c**3)], axis=-1)

    def _initial_guess(self, r: np.ndarray, z: np.ndarray) -> np.ndarray:
        i = int(np.argmax(z))
        return np.array([z[i], r[i], max(float(np.std(r)), 1e-3)])


class InverseAffineRegressor(_NonlinearRegressor):
    """Z = 1 / (a r + b), β = [a, b]: affine in disparity (Depth Anything's own model).

    ``fit`` solves the disparity-space least squares 1/Z = a r + b in closed form (the MiDaS
    alignment); ``disparity_design`` gives its rows [r, 1]. NaN where a r + b <= 0.
    """

    name = "inverse_affine"
    num_params = 2
    param_names = ("a", "b")

    @property
    def default_beta(self) -> np.ndarray:
        return np.array([1.0, 0.0])

    def disparity_design(self, rel: npt.ArrayLike) -> np.ndarray:
        """Rows [r, 1] of the disparity model 1/Z = a r + b, shape ``rel.shape + (2,)``."""
        r = np.asarray(rel, dtype=np.float64)
        return np.stack([r, np.ones_like(r)], axis=-1)

    def apply(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        a, b = self._beta(beta)
        r = np.asarray(rel, dtype=np.float64)
        disp = np.atleast_1d(a * r + b)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.reciprocal(disp)
        z[~(disp > 0)] = np.nan
        return z.reshape(r.shape)

    def jacobian(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        z = self.apply(rel, beta)
        r = np.asarray(rel, dtype=np.float64)
        return -(z * z)[..., None] * np.stack([r, np.ones_like(r)], axis=-1)

    def fit(self, rel: npt.ArrayLike, depth_m: npt.ArrayLike) -> np.ndarray:
        r, z = clean_samples(rel, depth_m, self.num_params)
        keep = z > 0
        if keep.sum() < 2:
            raise ValueError("inverse_affine: need at least 2 samples with positive depth")
        beta, *_ = np.linalg.lstsq(self.disparity_design(r[keep]), 1.0 / z[keep], rcond=None)
        return beta
