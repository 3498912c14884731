"""Simulated monocular depth estimator: the stand-in for Depth Anything V2 in simulation.

Turns a ground-truth metric depth map into a relative, disparity-like map (larger = nearer) with the
errors that users report for DA-V2 (see shared notes ``mde.md``): an unknown per-frame affine map in
disparity that drifts and jumps, a gamma-like non-linearity, a smooth spatial bias field, a bias that
grows near the camera, edge smoothing from a coarse patch grid, thin structures smeared into the
background, transparent/reflective objects replaced by what lies behind them, and spatially
correlated noise. The paper's regressor (eq. ``depth_regressor``) is then fitted to this output.

Order of the error model, per frame (d = 1/Z in 1/m, 0 where there is no surface):
    transparent fill -> thin-structure opening -> gamma -> near bias -> bias field
    -> patch-grid smoothing -> correlated noise -> raw = scale_t * d + shift_t, clipped at 0.

Calibration of the defaults (MiDaS evaluation: per-frame least-squares scale and shift in disparity,
then AbsRel in depth): ~0.055 +- 0.014 (60 seeds x 5 frames) on the analytic tabletop of
``tests/test_mde_sim.py`` and on frames of the default scenario rendered by ``sim.render``, inside
DA-V2's published 0.045 (NYUv2) .. 0.074 (KITTI). The slow bias field dominates it.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np


@dataclasses.dataclass(frozen=True)
class MdeErrorParams:
    """Error model of the simulated MDE. Plain numbers only, so it embeds in a TOML scenario file.

    Fractions are relative to the disparity 1/Z; "short side" is the image's shorter side in pixels,
    so spatial effects look the same at every resolution (the real network resizes to 518 px anyway).
    Setting an amplitude/probability/strength to 0 (and gamma to 1) switches that effect off.
    """

    scale_init: float = 2.5
    """Initial disparity scale: raw output units per 1/m (0.5 m -> ~5, 2 m -> ~1.25, like DA-V2)."""
    shift_init: float = 0.3
    """Initial disparity shift, raw output units; also (about) what sky / no-surface pixels get."""
    log_scale_walk_std: float = 0.01
    """Std per frame of the random walk of log(scale) (0.01 = 1 % flicker per frame)."""
    shift_walk_std: float = 0.01
    """Std per frame of the random walk of the shift, raw output units."""
    affine_reversion_frames: float = 300.0
    """Time constant (frames) pulling log(scale) and shift back to their initial values; 0 = pure walk."""
    jump_prob: float = 0.01
    """Probability per frame of a jump of scale and shift (brightness/content change)."""
    jump_log_scale_std: float = 0.15
    """Std of a jump of log(scale)."""
    jump_shift_std: float = 0.15
    """Std of a jump of the shift, raw output units."""
    gamma: float = 1.05
    """Exponent on disparity, d -> d_ref (d / d_ref)^gamma; users' lidar fits show ~0.9-1.1."""
    gamma_ref_depth_m: float = 1.0
    """Depth (m) left unchanged by the gamma non-linearity (d_ref = 1 / this)."""
    near_bias_frac: float = 0.04
    """Fractional disparity over-estimate at near_bias_ref_m (near objects worse than far ones)."""
    near_bias_ref_m: float = 0.5
    """Depth (m) at which the near bias equals near_bias_frac; it is capped at 3x below it."""
    near_bias_decay_m: float = 0.3
    """Decay length (m) of the near bias: bias = frac * exp(-(Z - ref) / decay)."""
    bias_field_amp: float = 0.09
    """Std of the smooth multiplicative bias field on disparity ("wobbly" flat surfaces)."""
    bias_field_corr_frac: float = 0.3
    """Correlation length of the bias field (Gaussian sigma), fraction of the short side."""
    bias_field_tau_frames: float = 150.0
    """Correlation time (frames) of the bias field's slow drift (AR(1)); 0 = frozen field."""
    patch_px: float = 14.0
    """ViT patch size in network-input pixels; the map is computed on this grid then upsampled
    bilinearly (edge smoothing, flying pixels). 0 = no smoothing."""
    network_short_side_px: float = 518.0
    """Network input's shorter side (DA-V2: 518)."""
    head_upsample: float = 4.0
    """Resolution the DPT head recovers over the patch grid (its finest fusion level is 4x; 1 = the raw
    1/14 token grid). Grid cells along the short side = network_short_side_px / patch_px * this."""
    thin_kernel_frac: float = 0.025
    """Width (fraction of the short side) below which structures are smeared into the background."""
    thin_strength: float = 0.7
    """How far (0..1, in disparity) a thin structure moves to the background behind it."""
    thin_rel_threshold: float = 0.02
    """A pixel is "thin" if morphological opening lowers its disparity by more than this fraction."""
    transparent_strength: float = 1.0
    """How far (0..1, in disparity) a transparent/reflective pixel moves to the depth behind it."""
    transparent_ring_px: int = 4
    """Width (px) of the ring around a transparent region used to fit its planar fill."""
    noise_std: float = 0.025
    """Std of the multiplicative, spatially correlated noise on disparity."""
    noise_corr_frac: float = 0.015
    """Correlation length of the noise (Gaussian sigma), fraction of the short side."""

    def __post_init__(self) -> None:
        if not self.scale_init > 0:
            raise ValueError(f"scale_init must be > 0, got {self.scale_init}")
        if self.shift_init < 0:
            raise ValueError(f"shift_init must be >= 0 (output is non-negative), got {self.shift_init}")
        for name in ("thin_strength", "transparent_strength", "jump_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not math.isfinite(v) or (v < 0 and f.name != "gamma"):
                raise ValueError(f"{f.name} must be finite and >= 0, got {v}")
        if not 0.5 <= self.gamma <= 2.0:
            raise ValueError(f"gamma must be in [0.5, 2], got {self.gamma}")
        if min(self.gamma_ref_depth_m, self.near_bias_decay_m, self.network_short_side_px, self.head_upsample) <= 0:
            raise ValueError("gamma_ref_depth_m, near_bias_decay_m, network_short_side_px, head_upsample must be > 0")

    @staticmethod
    def ideal(*, scale_init: float = 2.5, shift_init: float = 0.3) -> MdeErrorParams:
        """Every effect off: the output is exactly ``scale_init / Z + shift_init`` on every frame."""
        return MdeErrorParams(
            scale_init=scale_init, shift_init=shift_init, log_scale_walk_std=0.0, shift_walk_std=0.0,
            jump_prob=0.0, gamma=1.0, near_bias_frac=0.0, bias_field_amp=0.0, patch_px=0.0,
            thin_strength=0.0, transparent_strength=0.0, noise_std=0.0,
        )  # fmt: skip


@dataclasses.dataclass(frozen=True)
class MdeState:
    """The hidden per-frame truth of the last ``predict()``, for tests and oracles."""

    frame_index: int
    """Number of the frame since ``reset()``, from 0."""
    scale: float
    """Disparity scale of this frame: raw = scale * d + shift, d the (distorted) disparity in 1/m."""
    shift: float
    """Disparity shift of this frame, raw output units."""
    jumped: bool
    """Whether a jump of scale/shift happened on this frame."""


class _SmoothField:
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

    def sample(self, *, advance: bool) -> np.ndarray:
        """(H, W) float32 field; ``advance`` draws new white noise (or one AR(1) step) first."""
        if advance and self._rho < 1.0:
            new = self._rng.standard_normal(self._white.shape).astype(np.float32)
            self._white = self._rho * self._white + math.sqrt(1 - self._rho**2) * new
        blurred = cv2.GaussianBlur(self._white, (self._ksize, self._ksize), self._sigma_cells)
        m = self._margin
        inner = blurred[m : m + self._inner[0], m : m + self._inner[1]] * self._norm
        return cv2.resize(inner, (self._w, self._h), interpolation=cv2.INTER_LINEAR)


def _thin_parts(seg: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels removed by a binary opening of their own segment, all segments at once.

    A pixel survives the opening of its segment iff some kernel window holding it lies entirely in
    that segment, i.e. has one id only (window min == max): three morphology passes, not one per id.
    """
    s = seg.astype(np.float32)  # ids up to 2^24 stay exact
    uniform = (cv2.erode(s, kernel) == cv2.dilate(s, kernel)).astype(np.uint8)
    return cv2.dilate(uniform, kernel) == 0


class SimulatedMde:
    """A seeded, stateful simulated relative-depth model; call ``reset()`` then ``predict()`` per frame."""

    def __init__(self, params: MdeErrorParams, *, seed: int, image_size: tuple[int, int] = (240, 320)) -> None:
        """Args:
        params: the error model.
        seed: seed of the numpy Generator; equal seeds give equal outputs for equal inputs.
        image_size: (H, W) of every depth map passed to ``predict``.
        """
        self.params = params
        self.seed = int(seed)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        if min(self.image_size) <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
        self.reset()

    def reset(self) -> None:
        """Restart the temporal state (affine walk, bias-field drift) and the random stream."""
        p, (h, w) = self.params, self.image_size
        short = min(h, w)
        self._rng = np.random.default_rng(self.seed)
        self._log_scale = math.log(p.scale_init)
        self._shift = p.shift_init
        self._frame = -1
        rho = math.exp(-1.0 / p.bias_field_tau_frames) if p.bias_field_tau_frames > 0 else 1.0
        self._bias = _SmoothField(h, w, p.bias_field_corr_frac * short, rho, self._rng)
        self._noise = _SmoothField(h, w, max(p.noise_corr_frac * short, 0.5), 0.0, self._rng)
        # Odd size: an even kernel's off-centre anchor makes cv2's erode+dilate shift by a pixel.
        # A square (not a disc) because cv2 runs rectangular morphology separably: ~10x faster.
        k = int(round(p.thin_kernel_frac * short)) | 1
        self._thin_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)) if k >= 3 else None
        if p.patch_px > 0:
            cells = p.network_short_side_px / p.patch_px * p.head_upsample
            px_per_cell = short / cells
            self._grid = (max(int(round(w / px_per_cell)), 1), max(int(round(h / px_per_cell)), 1))
        else:
            self._grid = None
        self.last_state: MdeState | None = None

    # ----------------------------------------------------------------- temporal state
    def _step_affine(self) -> bool:
        """Advance log(scale) and shift by one frame (Ornstein-Uhlenbeck walk plus rare jumps)."""
        p = self.params
        rng = self._rng
        e_s, e_t, u, j_s, j_t = rng.standard_normal(), rng.standard_normal(), rng.random(), *rng.standard_normal(2)
        if self._frame == 0:
            return False  # frame 0 shows the initial scale and shift exactly
        a = 1.0 / p.affine_reversion_frames if p.affine_reversion_frames > 0 else 0.0
        self._log_scale += -a * (self._log_scale - math.log(p.scale_init)) + p.log_scale_walk_std * e_s
        self._shift += -a * (self._shift - p.shift_init) + p.shift_walk_std * e_t
        jumped = bool(u < p.jump_prob)
        if jumped:
            self._log_scale += p.jump_log_scale_std * j_s
            self._shift += p.jump_shift_std * j_t
        self._shift = abs(self._shift)  # reflect at 0: the output must stay non-negative
        return jumped

    # ----------------------------------------------------------------- spatial effects
    def _fill_transparent(
        self, d: np.ndarray, mask: np.ndarray, behind_depth_m: np.ndarray | None
    ) -> np.ndarray:
        """Move masked pixels' disparity towards what lies behind them (given, or a fitted plane)."""
        if behind_depth_m is not None:
            b = np.asarray(behind_depth_m, dtype=np.float32)
            if b.shape != d.shape:
                raise ValueError(f"behind_depth_m shape {b.shape} != image size {d.shape}")
            with np.errstate(divide="ignore"):
                target = np.where(np.isfinite(b) & (b > 0), 1.0 / b, 0.0).astype(np.float32)
        else:
            # A plane is affine in (u, v) in disparity, so an affine fit on the ring of surrounding
            # pixels is exactly the supporting plane when the object stands on one.
            target = d.copy()
            n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
            r = 2 * self.params.transparent_ring_px + 1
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
        s = self.params.transparent_strength
        return np.where(mask, d + s * (target - d), d).astype(np.float32)

    def _smear_thin(self, d: np.ndarray, seg: np.ndarray | None) -> np.ndarray:
        """Thin near structures -> the background behind them (grey opening = the surroundings)."""
        k = self._thin_kernel
        opened = cv2.morphologyEx(d, cv2.MORPH_OPEN, k)
        thin = (d - opened) > self.params.thin_rel_threshold * d
        if seg is not None:
            # With segments: only pixels in a thin part of their own object, so the rounded edges
            # of large objects are left alone.
            thin &= _thin_parts(seg, k)
        return np.where(thin, d + self.params.thin_strength * (opened - d), d).astype(np.float32)

    # ----------------------------------------------------------------- public
    def predict(
        self,
        depth_gt_m: np.ndarray,
        *,
        seg: np.ndarray | None = None,
        transparent_mask: np.ndarray | None = None,
        behind_depth_m: np.ndarray | None = None,
    ) -> np.ndarray:
        """Relative depth of one frame; advances the temporal state.

        Args:
            depth_gt_m: (H, W) ground-truth camera-z depth, metres; inf (or <= 0, NaN) = no surface.
            seg: optional (H, W) int segment ids; refines which pixels count as thin structures.
            transparent_mask: optional (H, W) bool, pixels of transparent/reflective objects.
            behind_depth_m: optional (H, W) depth of the scene without those objects; if None the
                masked regions are filled with the plane fitted to the disparity around them.

        Returns:
            (H, W) float32 disparity-like relative depth, >= 0, larger = nearer, of order 0..10.
        """
        p = self.params
        z = np.asarray(depth_gt_m, dtype=np.float32)
        if z.shape != self.image_size:
            raise ValueError(f"depth_gt_m shape {z.shape} != image_size {self.image_size}")
        self._frame += 1
        jumped = self._step_affine()
        valid = np.isfinite(z) & (z > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(valid, 1.0 / z, 0.0).astype(np.float32)

        if transparent_mask is not None and p.transparent_strength > 0:
            mask = np.asarray(transparent_mask, dtype=bool)
            if mask.shape != z.shape:
                raise ValueError(f"transparent_mask shape {mask.shape} != image size {z.shape}")
            if mask.any():
                d = self._fill_transparent(d, mask, behind_depth_m)
        if p.thin_strength > 0 and self._thin_kernel is not None:
            if seg is not None and np.shape(seg) != z.shape:
                raise ValueError(f"seg shape {np.shape(seg)} != image size {z.shape}")
            d = self._smear_thin(d, None if seg is None else np.asarray(seg))
        if p.gamma != 1.0:
            d_ref = 1.0 / p.gamma_ref_depth_m
            d = (d_ref * np.power(d / d_ref, p.gamma)).astype(np.float32)
        if p.near_bias_frac > 0:
            with np.errstate(divide="ignore"):
                zd = 1.0 / np.maximum(d, 1e-6)
            bias = np.minimum(p.near_bias_frac * np.exp((p.near_bias_ref_m - zd) / p.near_bias_decay_m),
                              3.0 * p.near_bias_frac)  # fmt: skip
            d = d * (1.0 + bias.astype(np.float32))
        bias_field = self._bias.sample(advance=self._frame > 0) if p.bias_field_amp > 0 else None
        if bias_field is not None:
            d = d * np.maximum(1.0 + p.bias_field_amp * bias_field, 0.2)
        if self._grid is not None:
            # The network sees the image on a coarse patch grid: area-average down, bilinear up.
            d = cv2.resize(cv2.resize(d, self._grid, interpolation=cv2.INTER_AREA),
                           (z.shape[1], z.shape[0]), interpolation=cv2.INTER_LINEAR)  # fmt: skip
        if p.noise_std > 0:
            d = d * np.maximum(1.0 + p.noise_std * self._noise.sample(advance=True), 0.2)
        scale = math.exp(self._log_scale)
        out = np.maximum(scale * d + self._shift, 0.0).astype(np.float32)
        self.last_state = MdeState(frame_index=self._frame, scale=scale, shift=self._shift, jumped=jumped)
        return out


def aligned_abs_rel(
    depth_rel: np.ndarray, depth_gt_m: np.ndarray, mask: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """MiDaS-style evaluation: least-squares scale and shift in disparity, then AbsRel in depth.

    Args:
        depth_rel: (H, W) relative disparity.
        depth_gt_m: (H, W) ground truth depth (inf = no surface, excluded).
        mask: optional (H, W) bool, pixels to evaluate.

    Returns:
        abs_rel: mean |Z_pred - Z| / Z over the evaluated pixels.
        depth_pred_m: (H, W) float64 aligned depth (NaN outside the evaluated pixels).
    """
    z = np.asarray(depth_gt_m, dtype=np.float64)
    valid = np.isfinite(z) & (z > 0)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    r = np.asarray(depth_rel, dtype=np.float64)[valid]
    A = np.stack([r, np.ones_like(r)], axis=1)
    (s, t), *_ = np.linalg.lstsq(A, 1.0 / z[valid], rcond=None)
    # As in the MiDaS evaluation, clamp the aligned disparity so a near-zero value cannot explode.
    disp = np.maximum(s * r + t, 1.0 / (10.0 * z[valid].max()))
    pred = np.full(z.shape, np.nan)
    pred[valid] = 1.0 / disp
    return float(np.mean(np.abs(pred[valid] - z[valid]) / z[valid])), pred
