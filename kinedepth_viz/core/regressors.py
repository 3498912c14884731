"""Depth regressors Z = f(r, β): relative depth -> metric depth (paper section "Depth Regressor").

The families are those of the paper's curve-fit table (polynomial of order 2, the default of eq.
depth_regressor; linear; power law; rational; logarithmic; Gaussian) plus ``inverse_affine``,
Z = 1 / (a r + b), the model Depth Anything itself implies (its output is affine in disparity).

Each family knows how to ``apply`` β to relative depth of any shape, ``fit`` β to samples, and its
``jacobian`` dZ/dβ (used for σ maps). Families linear in β also give their design rows H(r), which
the Kalman filter uses as its observation matrix (paper eq. observation_model).

Input transform (``RelTransform``), applied to the raw relative depth before any regressor:

- ``"identity"`` (default): r exactly as the depth model gives it, as in the paper;
- ``"normalize"``: r' = (r - lo) / (hi - lo) with lo, hi the 2nd and 98th percentiles of the same
  frame's relative depth *map* (``RelStats.from_map``), so keypoints and pixels share one mapping;
  this removes most of a per-frame affine flicker of the depth model when the scene is stable;
- ``"invert"``: r' = 1 / r (disparity -> a depth-like quantity), NaN where r <= 0.

``apply`` returns NaN where a family is undefined (r <= 0 for ``power``/``log``, a r + b <= 0 for
``inverse_affine``); callers mask with ``np.isfinite``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np
import numpy.typing as npt

RelTransform = Literal["identity", "normalize", "invert"]
REL_TRANSFORMS: tuple[str, ...] = ("identity", "normalize", "invert")


@dataclasses.dataclass(frozen=True)
class RelStats:
    """Per-frame statistics of a relative depth map used by the ``"normalize"`` transform."""

    lo: float
    """Low percentile (2nd) of the map's finite values."""
    hi: float
    """High percentile (98th) of the map's finite values; > lo."""

    @classmethod
    def from_map(cls, depth_rel: npt.ArrayLike, *, percentiles: tuple[float, float] = (2.0, 98.0)) -> RelStats:
        """Statistics of one frame's relative depth map (any shape; non-finite values ignored)."""
        arr = np.asarray(depth_rel, dtype=np.float64).ravel()
        arr = arr[np.isfinite(arr)]
        if arr.size == 0:
            raise ValueError("relative depth map has no finite value to normalise with")
        lo, hi = np.percentile(arr, percentiles)
        if not hi > lo:
            hi = lo + 1.0  # a constant map: keep the transform defined (a pure shift)
        return cls(lo=float(lo), hi=float(hi))


def transform_rel(rel: npt.ArrayLike, transform: RelTransform = "identity", *, stats: RelStats | None = None) -> np.ndarray:
    """Apply the documented input transform to raw relative depth (see module docstring).

    Args:
        rel: relative depth of any shape.
        transform: ``"identity"``, ``"normalize"`` or ``"invert"``.
        stats: for ``"normalize"``, the statistics of the frame's map; None: computed from ``rel``
            itself (only meaningful when ``rel`` is the map).

    Returns:
        float64 array of the same shape.
    """
    r = np.asarray(rel, dtype=np.float64)
    if transform == "identity":
        return r
    if transform == "normalize":
        s = RelStats.from_map(r) if stats is None else stats
        return (r - s.lo) / (s.hi - s.lo)
    if transform == "invert":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(r > 0, 1.0 / np.where(r > 0, r, 1.0), np.nan)
    raise ValueError(f"unknown rel transform {transform!r}; valid: {', '.join(REL_TRANSFORMS)}")


def _clean_samples(rel: npt.ArrayLike, depth_m: npt.ArrayLike, num_params: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(rel, dtype=np.float64).ravel()
    z = np.asarray(depth_m, dtype=np.float64).ravel()
    if r.shape != z.shape:
        raise ValueError(f"rel {r.shape} and depth_m {z.shape} must have the same number of samples")
    keep = np.isfinite(r) & np.isfinite(z)
    r, z = r[keep], z[keep]
    if r.size < num_params:
        raise ValueError(f"need at least {num_params} finite samples to fit, got {r.size}")
    return r, z


class Regressor:
    """One regressor family Z = f(r, β). Subclasses set the class attributes and methods."""

    name: str = ""
    """Registry name of the family."""
    num_params: int = 0
    """P, the length of β."""
    param_names: tuple[str, ...] = ()
    """Names of β's entries, in order."""
    is_linear: bool = False
    """True when Z = H(r) β (then ``design`` exists and a Kalman filter applies directly)."""

    @property
    def default_beta(self) -> np.ndarray:
        """(P,) a neutral β (for the polynomials the paper's initial [0, 1, 0]: Z = r)."""
        raise NotImplementedError

    def apply(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        """Metric depth (float64, same shape as ``rel``) from relative depth and β (P,)."""
        raise NotImplementedError

    def jacobian(self, rel: npt.ArrayLike, beta: npt.ArrayLike) -> np.ndarray:
        """dZ/dβ, shape ``rel.shape + (P,)``."""
        raise NotImplementedError

    def design(self, rel: npt.ArrayLike) -> np.ndarray:
        """Rows H(r), shape ``rel.shape + (P,)``, with Z = H(r) β. Only for linear families."""
        raise TypeError(f"regressor {self.name!r} is not linear in beta and has no design matrix")

    def fit(self, rel: npt.ArrayLike, depth_m: npt.ArrayLike) -> np.ndarray:
        """Least-squares β (P,) from samples; non-finite samples are ignored.

        Linear families solve in closed form; the others run scipy's least squares from an
        initial guess computed by a linearisation of the model.
        """
        raise NotImplementedError

    def _beta(self, beta: npt.ArrayLike) -> np.ndarray:
        b = np.asarray(beta, dtype=np.float64)
        if b.shape != (self.num_params,):
            raise ValueError(f"{self.name}: beta must have shape ({self.num_params},), got {b.shape}")
        return b

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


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
        r, z = _clean_samples(rel, depth_m, self.num_params)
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

        r, z = _clean_samples(rel, depth_m, self.num_params)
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
            sol = least_squares(residual, start, jac=jac, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                                max_nfev=2000)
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
        r, z = _clean_samples(rel, depth_m, self.num_params)
        keep = z > 0
        if keep.sum() < 2:
            raise ValueError("inverse_affine: need at least 2 samples with positive depth")
        beta, *_ = np.linalg.lstsq(self.disparity_design(r[keep]), 1.0 / z[keep], rcond=None)
        return beta


REGRESSORS: dict[str, Regressor] = {
    reg.name: reg
    for reg in (
        Poly2Regressor(),
        LinearRegressor(),
        PowerRegressor(),
        RationalRegressor(),
        LogRegressor(),
        GaussianRegressor(),
        InverseAffineRegressor(),
    )
}
"""All regressor families by name (instances are stateless and shared)."""


def get_regressor(name: str | Regressor) -> Regressor:
    """The regressor family called ``name`` (a ``Regressor`` passes through).

    Raises:
        ValueError: unknown name; the message lists the valid ones.
    """
    if isinstance(name, Regressor):
        return name
    try:
        return REGRESSORS[name]
    except KeyError:
        raise ValueError(f"unknown regressor {name!r}; valid: {', '.join(REGRESSORS)}") from None
