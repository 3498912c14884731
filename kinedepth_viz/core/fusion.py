"""Temporal fusion of the static scene's relative depth in reference coordinates (an anchoring option).

A per-frame fit of depth to r (an estimator's β, or the per-frame GT oracle) keeps whatever error
this frame's r has at a pixel: the depth model's fresh noise included (docs/simulator.md: 0.8 % of
disparity, new every frame). With the frame anchored to the static reference (``core.anchoring``),
a static pixel's r in reference coordinates, r' = (r_t - d_t) / s_t, is the same quantity on every
frame up to that fresh part, so its average over the frames where the pixel stayed static keeps the
frozen error and loses the fresh one (variance σ²/n after n frames). ``StaticFusion`` keeps that
average per pixel and returns the frame's map with the static pixels replaced by it, back in the
frame's own r (s_t · mean + d_t), so the metric-depth step and β are used unchanged.

Per pixel, a running mean of r' with weight max(1/n, 1/``frames``) (a mean over the first
``frames`` frames, then an exponential average of that time constant):

- **static**: the anchoring grid's cell of the pixel (``AnchorFit.static``: outside the dilated FK
  robot mask, finite, its residual within the inlier bound, not flagged by the anchoring's per-pixel
  change test), optionally eroded by ``erode_cells`` grid cells (default none: the robot mask is
  already dilated, and the change test below catches what it misses);
- **change test**: a static pixel whose r' differs from its mean by more than ``change_k`` robust
  standard deviations of the frame's relative innovations restarts from this frame's r';
- **reset**: every pixel that is not static on a frame (the robot passed, the scene changed) restarts
  when it is static again; everything restarts at a new reference (first frame, re-anchoring) and on
  a frame without a usable anchor (the map is then this frame's own).

Robot pixels and changed pixels keep this frame's r. What a longer window costs: the depth model's
spatial error may drift (the ``harsh`` profile's field, time constant 150 frames; ``calibrated`` has
none, docs/simulator.md); a drifting *error* of zero mean is reduced by a longer average too (an
AR(1) error of variance σ_b² and time constant τ, averaged with time constant N, keeps σ_b² τ / (τ + N)),
so the window is bounded only by what is not such an error; docs/anchoring.md gives the choice.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import numpy.typing as npt

from .anchoring import AnchorFit

__all__ = ["FusionConfig", "StaticFusion"]

_MAD_TO_STD = 1.4826


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Options of ``StaticFusion``."""

    frames: int = 50
    """Memory of the running mean: weight max(1/n, 1/frames) (1: no fusion). 50 = the time constant of
    the anchoring reference's own refresh (1 / ``AnchorConfig.refresh_rate``)."""
    change_k: float = 4.0
    """A static pixel whose relative innovation exceeds this many robust standard deviations restarts."""
    erode_cells: int = 0
    """Grid cells by which the anchoring's static cells are eroded before use (0: none; 1 fused fewer
    pixels and gained less on the tuning seeds 100..105, docs/checks/fusion_tuning.json)."""

    def __post_init__(self) -> None:
        if not (self.frames >= 1 and np.isfinite(self.change_k) and self.change_k > 0 and self.erode_cells >= 0):
            raise ValueError(f"fusion: invalid options {self!r}")


class StaticFusion:
    """Per-pixel running mean of r' on the static pixels (module doc). Feed frames in order."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = FusionConfig() if config is None else config
        self.reset()

    def reset(self) -> None:
        """Forget every pixel's mean."""
        self._mean: np.ndarray | None = None  # (H, W) float32 mean of r', reference coordinates
        self._n: np.ndarray | None = None  # (H, W) float32 frames in the mean (0: none)
        self._epoch: int | None = None
        self.fused_frac = 0.0
        """Fraction of the last frame's pixels that were given their fused value (n >= 2)."""

    @property
    def count(self) -> np.ndarray | None:
        """(H, W) frames in each pixel's mean after the last update (None before the first)."""
        return self._n

    def update(self, rel: npt.ArrayLike, fit: AnchorFit | None, stride: int) -> np.ndarray:
        """This frame's relative depth map with its static pixels replaced by their fused value.

        Args:
            rel: (H, W) the frame's relative depth.
            fit: the frame's ``AnchorFit`` (its ``static`` grid is needed; None or unusable: no fusion).
            stride: the anchoring grid's pixel stride (``StaticAnchor.stride``).

        Returns:
            (H, W) float32 map in the frame's own r: s_t · mean + d_t on the fused pixels, ``rel``
            elsewhere.
        """
        r = np.asarray(rel, dtype=np.float32)
        if fit is None or not fit.usable or fit.static is None:
            self.reset()
            return r
        if fit.epoch != self._epoch or fit.status != "anchored" or self._mean is None or self._mean.shape != r.shape:
            self.reset()
            self._mean = np.zeros(r.shape, dtype=np.float32)
            self._n = np.zeros(r.shape, dtype=np.float32)
            self._epoch = fit.epoch
        assert self._n is not None
        s, d = np.float32(fit.scale), np.float32(fit.shift)
        rp = r - d
        rp /= s
        static = _upsample(fit.static, stride, r.shape, self.config.erode_cells)
        static &= np.isfinite(rp)
        mean, n = self._mean, self._n
        old = n > 0
        old &= static
        # relative innovation |r' - mean| / |mean| of the pixels with a mean: its robust scale on a subsample,
        # then the test written without the division, |r' - mean| > k sigma max(|mean|, 1e-6)
        innov = rp - mean
        np.copyto(innov, 0, where=~static)  # NaN r' outside the static pixels: never used
        sub_old = old[::2, ::2]
        sub = innov[::2, ::2][sub_old] / np.maximum(np.abs(mean[::2, ::2][sub_old]), np.float32(1e-6))
        restart = None
        if sub.size >= 10:
            sigma = _MAD_TO_STD * float(np.median(np.abs(sub)))
            if sigma > 0:
                bound = np.abs(mean)
                np.maximum(bound, np.float32(1e-6), out=bound)
                bound *= np.float32(self.config.change_k * sigma)
                restart = np.abs(innov) > bound
                restart &= old
        n += 1
        n *= static  # not static: 0 (restarts when static again)
        if restart is not None:
            np.putmask(n, restart, np.float32(1))
        np.minimum(n, np.float32(self.config.frames), out=n)
        w = np.maximum(n, np.float32(1))
        np.reciprocal(w, out=w)  # 1 / min(n, frames): r' itself where n = 1 (restart or first frame)
        innov *= w
        mean += innov  # innov = 0 off the static pixels: their mean is kept (and unused: n = 0)
        use = n >= 2
        use &= static
        self.fused_frac = float(np.count_nonzero(use)) / use.size
        out = mean * s
        out += d
        np.copyto(out, r, where=~use)
        return out


def _upsample(grid: np.ndarray, stride: int, shape: tuple[int, ...], erode: int) -> np.ndarray:
    """(H, W) bool of a grid mask: each pixel takes its cell (pixel // stride, clipped), after eroding
    the grid by ``erode`` cells."""
    g = np.asarray(grid, dtype=bool)
    if erode > 0:
        k = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
        g = cv2.erode(g.view(np.uint8), k, borderType=cv2.BORDER_REPLICATE).view(bool)
    h, w = shape
    full = np.repeat(np.repeat(g, stride, axis=0), stride, axis=1)[:h, :w]
    if full.shape != (h, w):  # a grid shorter than the image: the last cell extends to the edge
        full = np.pad(full, ((0, h - full.shape[0]), (0, w - full.shape[1])), mode="edge")
    return np.ascontiguousarray(full)
