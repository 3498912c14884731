"""Spatial effects of the simulated MDE, each a function of one frame's content.

``SimulatedMde`` (``mde_sim.py``) chains them per frame; here they are plain functions of the
disparity map and what the renderer knows about the frame (segments, see-through mask, the depth
behind see-through objects, the RGB image), so each can be tested alone:

- :class:`SmoothField`: a Gaussian random field, frozen or drifting (AR(1)) in time;
- :class:`FrozenErrors`: the errors frozen in the image (bias field, detail error, per-segment gains)
  and their random streams, re-drawn when the network's input changes as a whole;
- :func:`fill_transparent`: transparent/reflective pixels move to the depth behind them;
- :func:`thin_parts` and :func:`smear_thin`: thin structures smeared into their background;
- :func:`textureless_weight`: 1 where the image has no texture, 0 where it has;
- :func:`segment_gains`: one frozen random number per segment id (a per-object depth error).
"""

from __future__ import annotations

import math

import cv2
import numpy as np


class SmoothField:
    """Unit-variance Gaussian random field with Gaussian correlation, cheap per frame.

    White noise on a grid of spacing sigma/2 px (plus a margin so the border is not special),
    Gaussian-blurred (sigma = 2 cells) then bilinearly upsampled: the blur fixes the correlation, and
    the kernel's energy gives the exact normalisation. Per frame the white grid follows an AR(1)
    process with coefficient ``rho`` (0 = fresh noise, 1 = frozen), so it keeps unit variance.
    """

    _SIGMA_CELLS = 2.0

    def __init__(self, h: int, w: int, sigma_px: float, rho: float, rng: np.random.Generator) -> None:
        self._h, self._w, self._rng = h, w, rng
        cell = max(sigma_px / self._SIGMA_CELLS, 1.0)
        sigma_cells = sigma_px / cell
        self._margin = int(math.ceil(3 * sigma_cells))
        self._inner = (max(int(math.ceil(h / cell)), 1) + 1, max(int(math.ceil(w / cell)), 1) + 1)
        shape = (self._inner[0] + 2 * self._margin, self._inner[1] + 2 * self._margin)
        self._ksize = 2 * self._margin + 1
        self._sigma_cells = sigma_cells
        k1 = cv2.getGaussianKernel(self._ksize, sigma_cells).ravel()
        self._norm = float(1.0 / np.sum(k1**2))  # std of blurred white noise = sum(k1^2) (separable)
        self._rho = float(rho)
        self._white = rng.standard_normal(shape).astype(np.float32)

    def redraw(self, rng: np.random.Generator) -> None:
        """Replace the white noise by a fresh draw from ``rng`` (a new field); later AR(1) steps use the own stream."""
        self._white = rng.standard_normal(self._white.shape).astype(np.float32)

    def sample(self, *, advance: bool) -> np.ndarray:
        """(H, W) float32 field; ``advance`` draws new white noise (or one AR(1) step) first."""
        if advance and self._rho < 1.0:
            new = self._rng.standard_normal(self._white.shape).astype(np.float32)
            self._white = self._rho * self._white + math.sqrt(1 - self._rho**2) * new
        blurred = cv2.GaussianBlur(self._white, (self._ksize, self._ksize), self._sigma_cells)
        m = self._margin
        inner = blurred[m : m + self._inner[0], m : m + self._inner[1]] * self._norm
        return cv2.resize(inner, (self._w, self._h), interpolation=cv2.INTER_LINEAR)


def gain_factor(x: np.ndarray) -> np.ndarray:
    """``np.maximum(1.0 + x, 0.2)`` of a float32 array computed in place in ``x`` (a temporary of the caller):
    a multiplicative error that keeps the disparity positive, the same float32 operations without a copy."""
    x += 1.0
    return np.maximum(x, 0.2, out=x)


def near_bias_factor(d: np.ndarray, frac: float, ref_m: float, decay_m: float) -> np.ndarray:
    """``1 + min(frac exp((ref_m - 1 / max(d, 1e-6)) / decay_m), 3 frac)`` of float32 disparities ``d`` (a new
    array): the near-range bias's factor, the same float32 operations done in place in one temporary."""
    bias = np.maximum(d, 1e-6)
    with np.errstate(divide="ignore"):
        np.divide(1.0, bias, out=bias)
    np.subtract(ref_m, bias, out=bias)
    bias /= decay_m
    np.exp(bias, out=bias)
    bias *= frac
    np.minimum(bias, 3.0 * frac, out=bias)
    bias += 1.0
    return bias


def fill_transparent(
    d: np.ndarray, mask: np.ndarray, behind_depth_m: np.ndarray | None, *, strength: float, ring_px: int
) -> np.ndarray:
    """Move masked pixels' disparity ``strength`` of the way to what lies behind them.

    Args:
        d: (H, W) float32 disparity, 1/m (0 = no surface).
        mask: (H, W) bool, the transparent/reflective pixels.
        behind_depth_m: (H, W) depth of the scene without those objects; None: the plane fitted to
            the disparity on a ring of ``ring_px`` around each masked component.
        strength: 0 = unchanged, 1 = exactly the depth behind.
        ring_px: ring width for the plane fit.
    """
    if behind_depth_m is not None:
        b = np.asarray(behind_depth_m, dtype=np.float32)
        if b.shape != d.shape:
            raise ValueError(f"behind_depth_m shape {b.shape} != image size {d.shape}")
        # only the masked pixels change: the same float32 operations on them alone
        m = np.asarray(mask, dtype=bool)
        out, bm, dm = d.astype(np.float32), b[m], d[m]
        with np.errstate(divide="ignore"):
            target_m = np.where(np.isfinite(bm) & (bm > 0), 1.0 / bm, 0.0).astype(np.float32, copy=False)
        out[m] = dm + strength * (target_m - dm)
        return out
    else:
        # A plane is affine in (u, v) in disparity, so an affine fit on the ring of surrounding
        # pixels is exactly the supporting plane when the object stands on one.
        target = d.copy()
        n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        r = 2 * ring_px + 1
        ring_kernel = np.ones((r, r), np.uint8)
        for i in range(1, n):
            comp = (labels == i).astype(np.uint8)
            ring = (cv2.dilate(comp, ring_kernel) > 0) & ~mask & (d > 0)
            rows, cols = np.nonzero(comp)
            rr, rc = np.nonzero(ring)
            if len(rr) < 3:
                target[rows, cols] = 0.0
                continue
            A = np.stack([rc, rr, np.ones_like(rr)], axis=1).astype(np.float64)
            coef, *_ = np.linalg.lstsq(A, d[rr, rc].astype(np.float64), rcond=None)
            fill = coef[0] * cols + coef[1] * rows + coef[2]
            target[rows, cols] = np.maximum(fill, 0.0)
    return np.where(mask, d + strength * (target - d), d).astype(np.float32, copy=False)


def thin_parts(seg: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels removed by a binary opening of their own segment, all segments at once.

    A pixel survives the opening of its segment iff some kernel window holding it lies entirely in
    that segment, i.e. has one id only (window min == max): three morphology passes, not one per id.
    """
    s = seg.astype(np.float32)  # ids up to 2^24 stay exact
    uniform = (cv2.erode(s, kernel) == cv2.dilate(s, kernel)).astype(np.uint8)
    return cv2.dilate(uniform, kernel) == 0


def smear_thin(
    d: np.ndarray, seg: np.ndarray | None, kernel: np.ndarray, *, strength: float, rel_threshold: float
) -> np.ndarray:
    """Thin near structures -> the background behind them (grey opening = the surroundings).

    A pixel is thin if the opening lowers its disparity by more than ``rel_threshold`` of it; with
    ``seg``, only pixels in a thin part of their own segment, so the rounded edges of large objects
    are left alone. Thin pixels move ``strength`` of the way to the opened disparity.
    """
    opened = cv2.morphologyEx(d, cv2.MORPH_OPEN, kernel)
    thin = (d - opened) > rel_threshold * d
    if seg is not None:
        thin &= thin_parts(seg, kernel)
    return np.where(thin, d + strength * (opened - d), d).astype(np.float32, copy=False)


def textureless_weight(rgb: np.ndarray, *, window_px: int, contrast: float) -> np.ndarray:
    """(H, W) float32 in [0, 1]: 1 where the image is flat, 0 where its local contrast >= ``contrast``.

    Local contrast is the standard deviation of the luminance (sRGB values / 255, channel mean) in a
    ``window_px`` box: the table's texture and the objects' outlines have it, the robot's uniformly
    coloured links and smoothly shaded surfaces do not.
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got shape {img.shape}")
    # the channel mean: r + g + b is an integer <= 765, exact in float32 however it is summed, so this is
    # img.astype(np.float32).mean(axis=2) to the bit, at a tenth of its cost
    lum = (img[..., 0].astype(np.float32) + img[..., 1] + img[..., 2]) / 3 / 255.0
    k = (max(int(window_px), 1),) * 2
    mean = cv2.blur(lum, k)
    var = cv2.blur(lum * lum, k)  # then in place: the same float32 operations without temporaries
    mean *= mean
    var -= mean
    np.maximum(var, 0.0, out=var)
    np.sqrt(var, out=var)
    var /= contrast
    np.subtract(1.0, var, out=var)
    return np.clip(var, 0.0, 1.0, out=var)


_DENSE_IDS = 1 << 16
"""Segment ids below this are looked up in a dense table (:func:`segment_gains`)."""


def segment_gains(seg: np.ndarray, seed: int, cache: dict[int, float], *, redraw: int = 0) -> np.ndarray:
    """(H, W) float32: one standard-normal number per segment id, 0 for id 0 (no surface).

    The number of id ``k`` is drawn from ``default_rng([seed, 2, k])`` (``[seed, 2, k, redraw]`` after
    the ``redraw``-th re-draw of :class:`FrozenErrors`): it depends on the seed and the id only, not on
    which segments a frame shows or in what order, so an object keeps its error for the whole
    recording. ``cache`` keeps the drawn numbers between frames.
    """
    seg = np.asarray(seg)
    # small non-negative ids (every renderer's): a dense table indexed by id; else sorted ids and a search
    dense = seg.size > 0 and seg.dtype.kind in "iu" and int(seg.min()) >= 0 and int(seg.max()) < _DENSE_IDS
    ids = np.flatnonzero(np.bincount(seg.ravel())) if dense else np.unique(seg)
    for k in ids:
        k = int(k)
        if k not in cache:
            key = [seed, 2, k] if redraw == 0 else [seed, 2, k, redraw]
            cache[k] = 0.0 if k == 0 else float(np.random.default_rng(key).standard_normal())
    if dense:
        lut = np.zeros(int(ids[-1]) + 1, dtype=np.float32)
        for k in ids:
            lut[k] = cache[int(k)]
        return lut[seg]
    lut_ids = np.fromiter(cache.keys(), dtype=np.int64)
    lut_vals = np.fromiter(cache.values(), dtype=np.float32)
    order = np.argsort(lut_ids)
    idx = np.searchsorted(lut_ids[order], seg.astype(np.int64))
    return lut_vals[order][idx]


class FrozenErrors:
    """The spatial errors a static camera sees frozen in the image, with their random streams.

    The smooth bias field ("wobble": frozen, or drifting by AR(1) when it has a correlation time), the
    fine detail error and one gain per segment id stand for a network's error as a function of its
    input image, which is the same on every frame while the camera and the scene stand still.
    :meth:`redraw` draws new ones for an input that changed as a whole (the camera moved). Streams:
    the detail error ``[seed, 3]``, the gains ``[seed, 2, id]`` (:func:`segment_gains`) and the bias
    field's first white noise from ``rng``, the caller's main stream (which also drives its
    drift); the k-th redraw takes ``[seed, 3, k]``, ``[seed, 2, id, k]`` and ``[seed, 4, k]``, so it
    leaves every other stream where it is.

    Attributes:
        bias: the bias field (``sample(advance=...)`` per frame).
        detail: (H, W) float32 unit-variance detail error.
        redraws: how many times :meth:`redraw` ran.

    Args:
        h, w: image size.
        seed: the model's seed.
        bias_px: correlation length of the bias field (Gaussian sigma), pixels.
        rho: its AR(1) coefficient per frame (1 = frozen).
        detail_px: correlation length of the detail error, pixels.
        rng: the stream of the bias field's first draw and of its drift.
    """

    def __init__(
        self, h: int, w: int, *, seed: int, bias_px: float, rho: float, detail_px: float, rng: np.random.Generator
    ) -> None:
        self.seed, self.redraws = seed, 0
        self._detail_shape = (h, w, detail_px)
        self.bias = SmoothField(h, w, bias_px, rho, rng)
        self.detail = self._draw_detail(np.random.default_rng([seed, 3]))
        self._gains: dict[int, float] = {}
        self._detail_gain: tuple | None = None  # (detail, std, gain_factor(std * detail)) while both stay

    def _draw_detail(self, rng: np.random.Generator) -> np.ndarray:
        h, w, sigma = self._detail_shape
        return SmoothField(h, w, sigma, 1.0, rng).sample(advance=False)

    def detail_gain(self, std: float) -> np.ndarray:
        """(H, W) read-only ``gain_factor(std * detail)``: the detail error's factor, kept while it is frozen."""
        kept = self._detail_gain
        if kept is None or kept[0] is not self.detail or kept[1] != std:
            gain = gain_factor(std * self.detail)
            gain.setflags(write=False)
            self._detail_gain = kept = (self.detail, std, gain)
        return kept[2]

    def segment_gains(self, seg: np.ndarray) -> np.ndarray:
        """(H, W) float32 gain of each pixel's segment (:func:`segment_gains` of the current draw)."""
        return segment_gains(seg, self.seed, self._gains, redraw=self.redraws)

    def redraw(self) -> None:
        """New bias field, detail error and segment gains, from the streams of the next redraw."""
        self.redraws += 1
        k = self.redraws
        self.bias.redraw(np.random.default_rng([self.seed, 4, k]))
        self.detail = self._draw_detail(np.random.default_rng([self.seed, 3, k]))
        self._gains = {}
