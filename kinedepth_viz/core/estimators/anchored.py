"""An estimator of β in static-scene reference coordinates (``core.anchoring``), usable around any estimator.

``AnchoredEstimator(inner)`` steps ``inner`` on the keypoints' relative depth mapped into the
reference, r' = (r - d_t) / s_t (``Observation.anchor``, built by ``ObservationSources(anchor=True)``),
so the inner estimator's β_ref describes one relation between r' and metric depth for the whole
history, whatever the depth model's per-frame scale and shift did. Its output is converted back to
the frame's own r, so every consumer (``pipeline.metric_depth``, the app, pick-and-place) uses it
like any estimate:

- polynomial families (``poly2``, ``linear``): Z = Σ_k β_k r'^k is again a polynomial of the same
  degree in r, with coefficients A(s, d) β_ref (binomial expansion);
- ``inverse_affine``: 1/Z = a r' + b = (a / s) r + (b - a d / s), the degree-1 case in disparity.

The covariance is A P Aᵀ plus the anchor's own uncertainty of (s, d) propagated through A.

When the reference changes (``AnchorFit.epoch``: a re-anchoring after a camera bump, or the first
reference after frames without one), the state of an inner KF (``set_state``) is carried into the
new coordinates:

- on a re-anchoring with a **bridge** (``AnchorFit.bridge``: the old reference mapped to the new one
  by the static scene's quantiles, r_new ≈ s_b r_old + d_b), exactly: β_new = A(s_b, d_b) β_old and
  P_new = A P Aᵀ, the whole history's state, whatever the depth model's scale and shift did at the
  bump frame (a jump there is a jump of β in the frame's own r);
- otherwise (no bridge: the scene changed; or the first reference after frames without an anchor)
  the last output β, in the previous frame's own r, which differs from the new reference by that
  frame's flicker (and by a whole jump if the depth model jumped at the bump frame).

On a re-anchoring the covariance is then widened by (``reanchor_frac`` · β)²: a camera that moved
gives the depth model a new input, whose frozen errors are not the old ones (docs/simulator.md), so
the keypoints must be able to move β.

Inner estimators without ``set_state`` (the LSTM, the hybrid) hold a network's weights, Adam moments,
hidden states and keypoint histories, trained online on inputs in the coordinates of the reference they
started in; no affine map of β carries those. They are kept in their **own** coordinates instead, and
their inputs and outputs are mapped: a cumulative map (s_c, d_c) from the current reference to the
inner's coordinates, r_inner = (r_ref - d_c) / s_c, identity at the start. At a bridged re-anchoring
the old reference is r_old = (r_new - d_b) / s_b, so the map composes to

    s_c <- s_b s_c,   d_c <- d_b + s_b d_c,

the inner steps on r_inner = (r - d_t - s_t d_c) / (s_t s_c) and its β is returned in the frame's own r
by A(s_t s_c, d_t + s_t d_c). The network never sees the re-anchoring: it goes on training, with its
history, on inputs in the coordinates it was trained in (nothing is widened: the network has no
covariance to widen, and the hybrid's default prior covariance is Σt each frame, not a carried P).
Its output is as continuous across the bump as the bridge is right. Without a bridge (the scene
changed; the first reference after frames without an anchor; a frame without an anchor, stepped in
its own r) it is reset and (s_c, d_c) returns to the identity: there is no map to its old coordinates.

The KF family keeps ``set_state`` (β_new = A β_old, P_new = A P Aᵀ), with (s_c, d_c) always the
identity: a KF's options are specified in the reference's coordinates (its process noise Σt is added
there each frame; kept in its old coordinates it would add Σt there, i.e. A Σt Aᵀ in the new
reference's, a different filter from the preset), the widening needs a state to widen, and the
no-bridge path needs ``set_state`` anyway to start from the last output. For a linear-Gaussian filter both are the same
change of variable except for Σt, so nothing is gained by switching; the KF path is bit-identical to
before. A frame without a usable anchor is stepped in the frame's own r (the estimator runs as without
anchoring) and the next reference starts from there.

With ``fusion`` (``core.fusion.FusionConfig``; off by default), ``map_rel`` gives the metric-depth step
the frame's relative depth map with its static pixels replaced by their temporal average in reference
coordinates (``core.fusion.StaticFusion``); without it ``map_rel`` returns the frame's own map.
"""

from __future__ import annotations

import dataclasses
from math import comb

import numpy as np

from ..anchoring import AnchorFit
from ..fusion import FusionConfig, StaticFusion
from ..types import BetaEstimate, Observation
from .base import Estimator

__all__ = ["ANCHORABLE_FAMILIES", "AnchoredEstimator", "reparametrize"]

ANCHORABLE_FAMILIES: dict[str, int] = {"poly2": 2, "linear": 1, "inverse_affine": 1}
"""Regressor family -> degree of its polynomial (in depth, or in disparity for inverse_affine): the
families whose form survives an affine change of r exactly."""


def reparametrize(family: str, scale: float, shift: float) -> np.ndarray:
    """(P, P) A with β_frame = A β_ref for r_ref = (r - shift) / scale (β ordered highest power first)."""
    if family not in ANCHORABLE_FAMILIES:
        raise ValueError(
            f"anchoring needs a regressor family whose form survives an affine change of r "
            f"({', '.join(ANCHORABLE_FAMILIES)}), got {family!r}"
        )
    n = ANCHORABLE_FAMILIES[family]
    A = np.zeros((n + 1, n + 1))
    # coefficient of r^j in ((r - d) / s)^k = C(k, j) (-d)^(k-j) / s^k; index 0 is the highest power
    for k in range(n + 1):
        for j in range(k + 1):
            A[n - j, n - k] = comb(k, j) * (-shift) ** (k - j) / scale**k
    return A


class AnchoredEstimator:
    """Wraps an estimator so that it works in the static reference's coordinates (module doc).

    Args:
        inner: the estimator stepped in reference coordinates (a family of ``ANCHORABLE_FAMILIES``).
        reanchor_frac: on a re-anchoring, P += diag((reanchor_frac · β)²) (0: no widening).
        use_bridge: carry the inner state through ``AnchorFit.bridge`` where the anchor gives one
            (False: always the last output β, the behaviour before the bridge; an inner without
            ``set_state`` is then reset at every new reference).
        fusion: fuse the static pixels' r' over time for the map (``map_rel``); None: off.
    """

    def __init__(
        self,
        inner: Estimator,
        *,
        reanchor_frac: float = 0.1,
        use_bridge: bool = True,
        fusion: FusionConfig | None = None,
    ) -> None:
        self.inner = inner
        self.family = inner.family
        reparametrize(self.family, 1.0, 0.0)  # an unsupported family fails here, not on the first frame
        if not (np.isfinite(reanchor_frac) and reanchor_frac >= 0):
            raise ValueError(f"anchored: reanchor_frac must be >= 0, got {reanchor_frac!r}")
        self.reanchor_frac = float(reanchor_frac)
        self.use_bridge = bool(use_bridge)
        self.fusion = None if fusion is None else StaticFusion(fusion)
        self.reset()

    def reset(self) -> None:
        """Reset the inner estimator; the next anchor's reference starts a new epoch."""
        self.inner.reset()
        self._epoch: int | str | None = None
        self._last: BetaEstimate | None = None
        self._fit: AnchorFit | None = None
        if self.fusion is not None:
            self.fusion.reset()
        self.num_reanchored = 0
        """Re-anchorings seen (camera moved or scene changed)."""
        self.num_unanchored = 0
        """Frames stepped without a usable anchor."""
        self.inner_map = (1.0, 0.0)
        """(s_c, d_c): r_inner = (r_ref - d_c) / s_c, the current reference in the coordinates of an inner
        estimator without ``set_state`` (module doc); the identity for a KF."""

    def step(self, obs: Observation) -> BetaEstimate:
        """Step the inner estimator on this frame's keypoints in reference coordinates."""
        fit = obs.anchor
        if fit is None:
            raise ValueError(
                "an anchored estimator needs observations with an anchor (ObservationSources(anchor=True))"
            )
        self._fit = fit
        epoch: int | str = fit.epoch if fit.usable else "frame"
        if epoch != self._epoch:
            self._change_coordinates(fit)
            self._epoch = epoch
        if not fit.usable:
            self.num_unanchored += 1
            est = self.inner.step(dataclasses.replace(obs, anchor=None))
            self._last = est
            return est
        s_c, d_c = self.inner_map
        est = self.inner.step(dataclasses.replace(obs, rel=(fit.to_reference(obs.rel) - d_c) / s_c, anchor=None))
        out = self._to_frame(est, fit)
        self._last = out
        return out

    def map_rel(self, depth_rel: np.ndarray) -> np.ndarray:
        """The relative depth map the metric-depth step uses for the frame last stepped: with ``fusion``,
        its static pixels fused over time (``core.fusion``); without it, ``depth_rel`` itself."""
        if self.fusion is None:
            return depth_rel
        fit = self._fit
        stride = 1
        if fit is not None and fit.static is not None:
            stride = max(1, int(round(depth_rel.shape[0] / fit.static.shape[0])))  # the anchoring grid's
        return self.fusion.update(depth_rel, fit, stride)

    def _frame_map(self, scale: float, shift: float) -> tuple[float, float]:
        """(S, D) with r_inner = (r - D) / S for a frame r = scale · r_ref + shift (module doc)."""
        s_c, d_c = self.inner_map
        return scale * s_c, shift + scale * d_c

    def _to_frame(self, est: BetaEstimate, fit: AnchorFit) -> BetaEstimate:
        A = reparametrize(self.family, *self._frame_map(fit.scale, fit.shift))
        mean = A @ est.mean
        cov = A @ est.cov @ A.T
        if np.all(np.isfinite(fit.cov)) and np.any(fit.cov):
            # the anchor's uncertainty of (s, d), by central differences of A(S(s, d), D(s, d)) β_inner
            J = np.empty((mean.shape[0], 2))
            for i, (ds, dd) in enumerate(((1e-6, 0.0), (0.0, 1e-6))):
                hi = reparametrize(self.family, *self._frame_map(fit.scale + ds, fit.shift + dd)) @ est.mean
                lo = reparametrize(self.family, *self._frame_map(fit.scale - ds, fit.shift - dd)) @ est.mean
                J[:, i] = (hi - lo) / 2e-6
            cov = cov + J @ fit.cov @ J.T
        return BetaEstimate(mean=mean, cov=0.5 * (cov + cov.T), family=est.family, nis=est.nis, num_used=est.num_used)

    def _change_coordinates(self, fit: AnchorFit) -> None:
        """Carry the inner state into the new coordinates (module doc)."""
        widen = fit.status == "reanchored"
        if widen:
            self.num_reanchored += 1
        last = self._last
        set_state = getattr(self.inner, "set_state", None)
        if last is None:
            return
        bridged = widen and self.use_bridge and fit.bridge is not None and isinstance(self._epoch, int)
        if set_state is None:
            if bridged:  # keep the network in its own coordinates: r_old = (r_new - d_b) / s_b composed in
                s_b, d_b = fit.bridge
                s_c, d_c = self.inner_map
                self.inner_map = (s_b * s_c, d_b + s_b * d_c)
            else:
                self.inner.reset()
                self.inner_map = (1.0, 0.0)
            return
        if bridged:
            # the inner state is in the old reference's coordinates; the bridge maps them to the new one
            A = reparametrize(self.family, *fit.bridge)
            mean, cov = A @ self.inner.beta, A @ self.inner.beta_cov @ A.T
        else:  # the last output, in the previous frame's own r: one flicker away from the new reference
            mean, cov = last.mean, last.cov
        if widen:
            cov = cov + np.diag((self.reanchor_frac * mean) ** 2)
        set_state(mean, cov)
