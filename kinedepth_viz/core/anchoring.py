"""Static-scene anchoring: each frame's relative depth aligned to a reference on the static pixels.

With a fixed camera most of the image does not move, so its metric depth does not change: a change
of its relative depth r from one frame to the next is the depth model's own per-frame scale/shift
(flicker, jumps; docs/simulator.md), measured on thousands of pixels. ``StaticAnchor`` fits

    r_t(u, v) = s_t · r_ref(u, v) + d_t

on a grid of pixels, robustly (Tukey-biweight IRLS from a quantile start; pixels that move, the robot's dilated silhouette and
pixels that have changed excluded), against a **reference** map r_ref, so ``(r_t - d_t) / s_t`` is
frame t's relative depth in reference coordinates: every keypoint of the whole history becomes a
sample of one regression (``core.estimators.anchored``).

The reference is never chained from frame-to-frame fits (regression dilution makes chained scale
estimates decay). It is the first frame, then:

- **filled** where it has no value yet (the robot stood there at the start) once the pixel is static;
- **replaced** per pixel where the scene changed (an object moved): a pixel whose residual exceeds
  ``change_k`` times the typical residual on ``change_frames`` frames in a row takes its current
  value in reference coordinates;
- **refreshed** on the static inliers by an exponential average of rate ``refresh_rate``, so it follows
  a depth model whose spatial error drifts; each frame is aligned to the reference first, so the
  average never changes the reference's scale or offset in expectation.

A frame is **re-anchored** (it becomes the new reference, ``status="reanchored"``) when its alignment
fails: fewer than ``min_inlier_frac`` of the usable grid pixels within ``inlier_k`` typical residuals
(a camera bump, a scene that changed entirely). A frame that cannot be anchored at all (no static
pixels, all relative depth NaN) gets ``status="unavailable"`` with the reason, and the estimator runs
as without anchoring. The typical residual is a running median of the frames' robust residual
scales, so one bad frame does not raise the bar for itself.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

__all__ = ["ANCHOR_STATUSES", "AnchorConfig", "AnchorFit", "AnchorTrack", "StaticAnchor", "grid_stride"]

AnchorStatus = Literal["reference", "anchored", "reanchored", "unavailable"]
ANCHOR_STATUSES: tuple[str, ...] = ("reference", "anchored", "reanchored", "unavailable")
"""``reference``: the first frame (s = 1, d = 0 by definition); ``anchored``: aligned to the reference;
``reanchored``: the alignment failed and this frame is the new reference (a discontinuity for the
estimator); ``unavailable``: no alignment possible (``AnchorFit.reason`` says why)."""

_MAD_TO_STD = 1.4826


@dataclasses.dataclass(frozen=True)
class AnchorConfig:
    """Options of ``StaticAnchor`` (defaults: the values used by the ``*_anchored`` presets)."""

    grid_short_side: int = 60
    """Grid samples along the image's short side (stride = short side // this): 80 x 60 at 640x480."""
    robust_k: float = 2.0
    """Robustness of the fit: Tukey's biweight cuts off at this + 2.685 robust standard deviations."""
    iterations: int = 4
    """IRLS iterations (the first is an ordinary least-squares fit)."""
    inlier_k: float = 3.0
    """A pixel is an inlier when |residual| <= this times the typical residual."""
    min_inlier_frac: float = 0.5
    """Fewest inliers (fraction of the usable grid pixels) for a frame to count as aligned."""
    min_static_frac: float = 0.1
    """Fewest usable grid pixels (finite, outside the exclusion mask), as a fraction of the grid."""
    bridge_tol: float = 0.01
    """Re-anchoring: the quantile bridge (``AnchorFit.bridge``) is kept when its quantiles' median
    distance from a line is within this fraction of their 5-95 % range."""
    change_k: float = 4.0
    """Per-pixel change test: |residual| above this times the typical residual ..."""
    change_frames: int = 5
    """... on this many frames in a row replaces the pixel's reference value."""
    refresh_rate: float = 0.02
    """Rate of the exponential average that refreshes the reference on the static inliers (0: frozen)."""
    typical_window: int = 30
    """Frames of the running median of the residual scale."""

    def __post_init__(self) -> None:
        checks = {
            "grid_short_side": self.grid_short_side >= 4,
            "robust_k": np.isfinite(self.robust_k) and self.robust_k > 0,
            "iterations": self.iterations >= 1,
            "inlier_k": np.isfinite(self.inlier_k) and self.inlier_k > 0,
            "min_inlier_frac": 0 <= self.min_inlier_frac <= 1,
            "min_static_frac": 0 < self.min_static_frac <= 1,
            "bridge_tol": np.isfinite(self.bridge_tol) and self.bridge_tol >= 0,
            "change_k": np.isfinite(self.change_k) and self.change_k > 0,
            "change_frames": self.change_frames >= 1,
            "refresh_rate": 0 <= self.refresh_rate < 1,
            "typical_window": self.typical_window >= 1,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"anchoring: invalid {', '.join(f'{k}={getattr(self, k)!r}' for k in bad)}")


@dataclasses.dataclass(frozen=True)
class AnchorFit:
    """One frame's alignment r_t = s · r_ref + d to the static reference."""

    scale: float
    """s (1 for a reference frame; NaN when unavailable)."""
    shift: float
    """d (0 for a reference frame; NaN when unavailable)."""
    cov: np.ndarray
    """(2, 2) covariance of (s, d) from the weighted fit (zeros for a reference frame)."""
    status: AnchorStatus
    """One of ``ANCHOR_STATUSES``."""
    epoch: int
    """Index of the reference this fit is relative to (increments at every new reference)."""
    inlier_frac: float = float("nan")
    """Fraction of the usable grid pixels within ``inlier_k`` typical residuals."""
    residual: float = float("nan")
    """Robust standard deviation of the fit's residual (reference units)."""
    static_frac: float = float("nan")
    """Usable grid pixels (finite, not excluded), as a fraction of the grid."""
    reason: str = ""
    """Why the frame was re-anchored or could not be anchored (empty otherwise)."""
    bridge: tuple[float, float] | None = None
    """On a re-anchoring: (s, d) with this frame ≈ s · old reference + d *in distribution*, from the
    5..95 % quantiles of both on the shared static grid pixels (a bumped camera sees the same scene a few pixels
    away, so pixels no longer correspond but the histogram of the static scene's depth stays); None
    where the quantiles do not match a line (the scene changed) or on any other status."""
    static: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)
    """(grid) bool: the grid pixels static on this frame (usable, with a reference value, within the
    inlier bound, not replaced or filled; on a new reference: the usable ones), for ``core.fusion``;
    None when unavailable."""

    @property
    def usable(self) -> bool:
        """True when (s, d) map this frame into the reference (every status but ``unavailable``)."""
        return self.status != "unavailable"

    def to_reference(self, rel: npt.ArrayLike) -> np.ndarray:
        """Relative depth of this frame in reference coordinates, (r - d) / s."""
        return (np.asarray(rel, dtype=np.float64) - self.shift) / self.scale


def grid_stride(height: int, width: int, grid_short_side: int) -> int:
    """Pixel stride of the anchoring grid for an image size."""
    return max(1, min(height, width) // grid_short_side)


class StaticAnchor:
    """Aligns each frame's relative depth to a static reference (module doc). Feed frames in order."""

    def __init__(self, config: AnchorConfig | None = None) -> None:
        self.config = AnchorConfig() if config is None else config
        self.reset()

    def reset(self) -> None:
        """Forget the reference: the next usable frame becomes it."""
        self._ref: np.ndarray | None = None  # grid of r_ref, NaN where unknown
        self._changed: np.ndarray | None = None  # consecutive-change counters per grid pixel
        self._typical: list[float] = []
        self.epoch = -1

    def stride(self, height: int, width: int) -> int:
        """Pixel stride of the grid for an image size (``grid_stride``)."""
        return grid_stride(height, width, self.config.grid_short_side)

    def grid(self, img: npt.ArrayLike) -> np.ndarray:
        """The grid samples (pixel centres every ``stride`` pixels, offset half a stride) of an image."""
        a = np.asarray(img)
        s = self.stride(a.shape[0], a.shape[1])
        return a[s // 2 :: s, s // 2 :: s]

    def update(self, rel: npt.ArrayLike, exclude: npt.ArrayLike | None = None) -> AnchorFit:
        """Align frame ``rel`` (H, W) to the reference. ``exclude``: bool mask of pixels that may move (the
        robot's dilated silhouette), of the image's shape or already of the grid's (``grid``). Returns
        the fit; the reference is updated as the module doc says."""
        r = np.asarray(rel)
        if r.ndim != 2:
            raise ValueError(f"anchoring: relative depth must be 2-D, got shape {r.shape}")
        y = self.grid(r)
        ex = None
        if exclude is not None:
            ex = np.asarray(exclude, dtype=bool)
            if ex.shape == r.shape:
                ex = self.grid(ex)
            elif ex.shape != y.shape:
                raise ValueError(
                    f"anchoring: exclude mask {ex.shape} is neither the image {r.shape} nor the grid {y.shape}"
                )
        return self.update_grid(y, ex)

    def update_grid(self, samples: npt.ArrayLike, exclude: npt.ArrayLike | None = None) -> AnchorFit:
        """``update`` on a frame's grid samples (``grid``: e.g. cached once per frame by the app), with
        ``exclude`` on the same grid. A grid of another shape than the reference's starts a new one."""
        y = np.asarray(samples, dtype=np.float64)
        usable = np.isfinite(y)
        if exclude is not None:
            ex = np.asarray(exclude, dtype=bool)
            if ex.shape != y.shape:
                raise ValueError(f"anchoring: exclude mask {ex.shape} != grid {y.shape}")
            usable &= ~ex
        static_frac = float(usable.mean()) if usable.size else 0.0
        if self._ref is not None and self._ref.shape != y.shape:
            self.reset()
        if static_frac < self.config.min_static_frac:
            why = (
                "relative depth is not finite anywhere"
                if not np.isfinite(y).any()
                else f"only {100 * static_frac:.0f} % of the image is static (need {100 * self.config.min_static_frac:.0f} %)"
            )
            return self._unavailable(why, static_frac)
        if self._ref is None:
            return self._new_reference(y, usable, static_frac, "reference", "")
        return self._align(y, usable, static_frac)

    # ------------------------------------------------------------------ internals
    def _unavailable(self, reason: str, static_frac: float) -> AnchorFit:
        nan = float("nan")
        return AnchorFit(
            nan, nan, np.full((2, 2), nan), "unavailable", self.epoch, static_frac=static_frac, reason=reason
        )

    def _new_reference(
        self, y: np.ndarray, usable: np.ndarray, static_frac: float, status: str, reason: str,
        bridge: tuple[float, float] | None = None,
    ) -> AnchorFit:  # fmt: skip
        self._ref = np.where(usable, y, np.nan)
        self._changed = np.zeros(y.shape, dtype=np.int32)
        self.epoch += 1
        return AnchorFit(
            1.0, 0.0, np.zeros((2, 2)), status, self.epoch, inlier_frac=1.0, residual=0.0,
            static_frac=static_frac, reason=reason, bridge=bridge, static=usable,
        )  # fmt: skip

    def _typical_residual(self) -> float | None:
        return float(np.median(self._typical)) if self._typical else None

    def _align(self, y: np.ndarray, usable: np.ndarray, static_frac: float) -> AnchorFit:
        cfg, ref = self.config, self._ref
        assert ref is not None and self._changed is not None
        both = usable & np.isfinite(ref) & (self._changed == 0)
        n_usable = int(both.sum())
        if n_usable < 3 or n_usable < cfg.min_static_frac * y.size:
            return self._new_reference(
                y, usable, static_frac, "reanchored", "too few static pixels shared with the reference"
            )
        x, yy = ref[both], y[both]
        s, d, cov, sigma = _robust_line(x, yy, cfg.robust_k, cfg.iterations)
        typical = self._typical_residual()
        bar = sigma if typical is None else typical
        res_all = y - (s * ref + d)
        inlier = np.abs(res_all[both]) <= cfg.inlier_k * bar
        inlier_frac = float(inlier.mean())
        if not (np.isfinite(s) and s > 0) or inlier_frac < cfg.min_inlier_frac:
            reason = (
                f"alignment failed: {100 * inlier_frac:.0f} % inliers (need {100 * cfg.min_inlier_frac:.0f} %); "
                "the camera moved or the scene changed"
            )
            self._typical.clear()
            bridge = _quantile_bridge(x, yy, cfg.bridge_tol)
            return self._new_reference(y, usable, static_frac, "reanchored", reason, bridge)
        self._typical.append(sigma)
        del self._typical[: -cfg.typical_window]
        bar = self._typical_residual()
        aligned = (y - d) / s
        # per-pixel change: counts of consecutive large residuals; a persistent change replaces the pixel
        big = usable & np.isfinite(ref) & (np.abs(res_all) > cfg.change_k * bar)
        self._changed = np.where(big, self._changed + 1, 0)
        replace = self._changed >= cfg.change_frames
        fill = usable & ~np.isfinite(ref)
        ref = np.where(replace | fill, aligned, ref)
        self._changed[replace] = 0
        calm = usable & np.isfinite(ref) & (np.abs(res_all) <= cfg.inlier_k * bar) & ~replace & ~fill
        if cfg.refresh_rate > 0:
            ref = np.where(calm, ref + cfg.refresh_rate * (aligned - ref), ref)
        self._ref = ref
        return AnchorFit(
            float(s), float(d), cov, "anchored", self.epoch, inlier_frac=inlier_frac, residual=float(sigma),
            static_frac=static_frac, static=calm,
        )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class AnchorTrack:
    """A run's anchoring over T frames: the app's plots (``app.tuning.TuningResult.anchor``), ``eval --json``."""

    scale: np.ndarray
    """(T,) s_t of r_t = s_t r_ref + d_t (NaN where unavailable or not reached)."""
    shift: np.ndarray
    """(T,) d_t, relative-depth units (NaN where unavailable or not reached)."""
    inlier_frac: np.ndarray
    """(T,) fraction of the usable grid pixels within the inlier bound (NaN where unavailable)."""
    status: tuple[str, ...]
    """(T,) ``core.anchoring.ANCHOR_STATUSES`` ("" where the frame was not reached)."""
    reason: tuple[str, ...]
    """(T,) why a frame was re-anchored or could not be anchored ("" otherwise)."""

    @classmethod
    def from_fits(cls, fits: list[AnchorFit | None]) -> AnchorTrack:
        """The track of one fit per frame (None: the frame was not reached)."""
        nan = float("nan")
        return cls(
            scale=np.array([nan if f is None else f.scale for f in fits], dtype=np.float64),
            shift=np.array([nan if f is None else f.shift for f in fits], dtype=np.float64),
            inlier_frac=np.array([nan if f is None or not f.usable else f.inlier_frac for f in fits], dtype=np.float64),
            status=tuple("" if f is None else f.status for f in fits),
            reason=tuple("" if f is None else f.reason for f in fits),
        )

    def frames(self, status: str) -> list[int]:
        """Indices of the frames with ``status``."""
        return [i for i, s in enumerate(self.status) if s == status]

    def summary(self) -> str:
        """One line: re-anchorings and unavailable frames of the run."""
        parts = []
        for status, what in (("reanchored", "re-anchored"), ("unavailable", "unavailable")):
            idx = self.frames(status)
            shown = ", ".join(map(str, idx[:8])) + (", ..." if len(idx) > 8 else "")
            parts.append(f"{what} at {len(idx)} frame{'s' * (len(idx) != 1)}" + (f" ({shown})" if idx else ""))
        return "; ".join(parts)

    def to_json(self) -> dict[str, Any]:
        """Plain lists (NaN as None) for a JSON file."""

        def floats(a: np.ndarray) -> list[float | None]:
            return [float(x) if np.isfinite(x) else None for x in a]

        return {
            "scale": floats(self.scale),
            "shift": floats(self.shift),
            "inlier_frac": floats(self.inlier_frac),
            "status": list(self.status),
            "reason": list(self.reason),
        }


def _robust_line(x: np.ndarray, y: np.ndarray, k: float, iterations: int) -> tuple[float, float, np.ndarray, float]:
    """Robust fit y = s x + d. Returns (s, d, cov of (s, d), robust residual std).

    Start: s from the ratio of the interquartile ranges, d from the median of y - s x (both unmoved by
    up to a quarter of gross outliers). Then IRLS with Tukey's biweight at ``k`` + 2.685 robust standard
    deviations (4.685 for k = 2: 95 % efficiency on Gaussian residuals), which gives a gross outlier
    (a person walking by) no weight at all, where Huber weights would still let it pull.
    """
    qx, qy = np.percentile(x, [25, 75]), np.percentile(y, [25, 75])
    if not qx[1] > qx[0]:
        return float("nan"), float("nan"), np.full((2, 2), np.nan), float("nan")
    s = float((qy[1] - qy[0]) / (qx[1] - qx[0]))
    d = float(np.median(y - s * x))
    c = k + 2.685
    w = np.ones_like(x)
    sigma = float("nan")
    for _ in range(iterations):
        res = y - (s * x + d)
        sigma = float(_MAD_TO_STD * np.median(np.abs(res - np.median(res))))
        if not sigma > 0:
            break
        u = res / (c * sigma)
        w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        sw = w.sum()
        if not sw > 0:
            break
        mx, my = (w * x).sum() / sw, (w * y).sum() / sw
        dx = x - mx
        sxx = (w * dx * dx).sum()
        if not sxx > 0:
            return float("nan"), float("nan"), np.full((2, 2), np.nan), float("nan")
        s = float((w * dx * (y - my)).sum() / sxx)
        d = float(my - s * mx)
    res = y - (s * x + d)
    sigma = float(_MAD_TO_STD * np.median(np.abs(res - np.median(res))))
    # covariance of the weighted fit: sigma^2 (X^T W X)^-1 with X = [x, 1]
    sw, swx, swxx = w.sum(), (w * x).sum(), (w * x * x).sum()
    det = sw * swxx - swx * swx
    cov = (sigma**2 / det) * np.array([[sw, -swx], [-swx, swxx]]) if det > 0 else np.full((2, 2), np.nan)
    return s, d, cov, sigma


def _quantile_bridge(x: np.ndarray, y: np.ndarray, tol: float) -> tuple[float, float] | None:
    """(s, d) of the line through the 5..95 % quantiles of y against those of x, or None when they do
    not follow one (not the same scene): the median distance of a quantile from the line above ``tol``
    times the 5-95 % range of y. A few quantiles may sit off the line (a depth edge of the scene moved by
    a few pixels shifts the quantiles around it): the line is refitted without those more than 3 median
    distances off."""
    q = np.linspace(5.0, 95.0, 19)
    qx, qy = np.percentile(x, q), np.percentile(y, q)
    span = qy[-1] - qy[0]
    if not (qx[-1] > qx[0] and span > 0):
        return None
    keep = np.ones(q.shape, dtype=bool)
    for _ in range(2):
        s, d = np.polyfit(qx[keep], qy[keep], 1)
        dev = np.abs(qy - (s * qx + d))
        keep = dev <= 3 * np.median(dev) + 1e-12 * span
    if not (np.isfinite(s) and s > 0) or np.median(dev) > tol * span:
        return None
    return float(s), float(d)
