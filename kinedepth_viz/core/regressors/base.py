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


def transform_rel(
    rel: npt.ArrayLike, transform: RelTransform = "identity", *, stats: RelStats | None = None
) -> np.ndarray:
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


def clean_samples(rel: npt.ArrayLike, depth_m: npt.ArrayLike, num_params: int) -> tuple[np.ndarray, np.ndarray]:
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
