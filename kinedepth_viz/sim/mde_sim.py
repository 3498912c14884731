"""Simulated monocular depth estimator: the stand-in for Depth Anything V2 in simulation.

Turns a ground-truth metric depth map into a relative, disparity-like map (larger = nearer) with the
errors that users report for DA-V2 (shared notes ``mde.md``). Where it sits: ``generate.Simulation``
and the pick-and-place episodes call :meth:`SimulatedMde.predict` on every rendered frame.

Two kinds of error, as a static camera shows them:

- **global, per frame**: an unknown affine map in disparity, raw = scale_t * d + shift_t, whose
  scale and shift follow a slow mean-reverting walk, flicker independently every frame and jump
  now and then;
- **spatial, tied to content**: a function of what the frame shows (its depth, segments, see-through
  objects, texture), so it is the same on every frame where the scene is static: the see-through
  fill, thin-structure smear, gamma, near bias, a per-segment depth error, a frozen low-frequency
  "wobble" stronger on texture-less surfaces, the patch grid's edge smoothing (mixing in the far
  value no-surface pixels read), a frozen fine detail error; plus small fresh noise every frame.

Order per frame (d = 1/Z in 1/m; no-surface pixels get 1/void_depth_m, or 0):
    see-through fill -> thin-structure smear -> gamma -> near bias -> segment error -> wobble
    -> patch-grid smoothing -> detail error -> noise -> (no-surface pixels reset) -> raw = scale_t d + shift_t >= 0.

The numbers live in :class:`MdeErrorParams`; its defaults are the ``calibrated`` profile, and
``mde_profiles.py`` holds the named profiles (``calibrated``, ``harsh``) and resolves a scenario's
``[mde]`` section. The spatial effects themselves are functions in ``mde_effects.py``. When the camera
moves (a scene event, ``generate.Simulation``), :meth:`SimulatedMde.redraw_frozen` draws new frozen errors.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from . import mde_effects
from .mde_effects import FrozenErrors, SmoothField, fill_transparent, gain_factor, smear_thin, textureless_weight


class MdeParamError(ValueError):
    """An :class:`MdeErrorParams` value out of range; ``key`` names the field."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


_INF = math.inf
_RANGES: dict[str, tuple[float, float]] = {
    "gamma": (0.5, 2.0),
    "jump_prob": (0.0, 1.0),
    "near_bias_frac": (0.0, 1.0),
    "segment_scale_std": (0.0, 0.5),
    "bias_field_amp": (0.0, 1.0),
    "bias_field_corr_frac": (0.0, 1.0),
    "textureless_contrast": (1e-6, 1.0),
    "texture_window_frac": (0.0, 1.0),
    "thin_kernel_frac": (0.0, 1.0),
    "thin_strength": (0.0, 1.0),
    "thin_rel_threshold": (0.0, 1.0),
    "transparent_strength": (0.0, 1.0),
    "detail_std": (0.0, 1.0),
    "noise_std": (0.0, 1.0),
    "noise_corr_frac": (0.0, 1.0),
}
"""Closed range of each field that has one; every other field must be finite and >= 0."""
_POSITIVE = ("scale_init", "gamma_ref_depth_m", "near_bias_decay_m", "network_short_side_px", "head_upsample")


@dataclasses.dataclass(frozen=True)
class MdeErrorParams:
    """Error model of the simulated MDE. Plain numbers only, so it embeds in a TOML scenario file.

    The defaults are the ``calibrated`` profile (``docs/simulator.md``, "Depth model", gives each
    effect's source and how the amplitudes were chosen). Fractions are relative to the disparity
    1/Z; "short side" is the image's shorter side in pixels, so spatial effects look the same at
    every resolution (the real network resizes to 518 px anyway). Setting an amplitude, probability
    or strength to 0 (and gamma to 1) switches that effect off.
    """

    scale_init: float = 2.5
    """Initial disparity scale: raw output units per 1/m (0.5 m -> ~5, 2 m -> ~1.25, like DA-V2's
    raw range of 0..~7, shared notes ``mde.md``)."""
    shift_init: float = 0.3
    """Initial disparity shift, raw output units; what a no-surface pixel reads when void_depth_m = 0."""
    log_scale_walk_std: float = 0.003
    """Std per frame of the slow random walk of log(scale) (it accumulates; see the reversion)."""
    shift_walk_std: float = 0.003
    """Std per frame of the slow random walk of the shift, raw output units."""
    affine_reversion_frames: float = 150.0
    """Time constant (frames) pulling log(scale) and shift back to their initial values; 0 = pure walk."""
    flicker_log_scale_std: float = 0.01
    """Std of an independent per-frame offset of log(scale) that does not accumulate: the flicker of
    a per-frame network on video (DA-V2 issue 85; the Video Depth Anything paper's motivation)."""
    flicker_shift_std: float = 0.01
    """Std of the independent per-frame offset of the shift, raw output units."""
    jump_prob: float = 0.01
    """Probability per frame of a jump of scale and shift (brightness/content change, DA-V2 issue 85)."""
    jump_log_scale_std: float = 0.1
    """Std of a jump of log(scale)."""
    jump_shift_std: float = 0.1
    """Std of a jump of the shift, raw output units."""
    gamma: float = 1.1
    """Exponent on disparity, d -> d_ref (d / d_ref)^gamma; users' lidar fits show ~0.9-1.1
    (Depth-Anything issue 101). The top of that range: the larger gamma, the more the depth-vs-r
    curve bends and the further the paper's quadratic beats a line (its curve-fit table)."""
    gamma_ref_depth_m: float = 1.0
    """Depth (m) left unchanged by the gamma non-linearity (d_ref = 1 / this)."""
    near_bias_frac: float = 0.04
    """Fractional disparity over-estimate at near_bias_ref_m (near objects worse than far ones,
    shared notes ``mde.md``)."""
    near_bias_ref_m: float = 0.5
    """Depth (m) at which the near bias equals near_bias_frac; it is capped at 3x below it."""
    near_bias_decay_m: float = 0.3
    """Decay length (m) of the near bias: bias = frac * exp(-(Z - ref) / decay)."""
    segment_scale_std: float = 0.015
    """Std of a frozen per-segment disparity error (1 + std g_k, g_k one normal number per segment
    id): each object (each robot link) sits slightly nearer or farther than it is, and keeps that
    error while it moves (issue 11: errors tied to content). Needs ``seg``."""
    bias_field_amp: float = 0.01
    """Std of the smooth multiplicative field on disparity: "wobbly" flat surfaces (shared notes
    ``mde.md``); multiplied by (1 + textureless_gain) on texture-less pixels."""
    bias_field_corr_frac: float = 0.15
    """Correlation length of the bias field (Gaussian sigma), fraction of the short side."""
    bias_field_tau_frames: float = 0.0
    """Correlation time (frames) of the bias field's drift (AR(1)); 0 = frozen in the image, so a
    static camera sees the same wobble on the static scene in every frame (issue 11)."""
    textureless_gain: float = 1.0
    """Extra wobble on texture-less pixels: amplitude bias_field_amp * (1 + gain * w), w = 1 on a flat
    image patch, 0 at contrast >= textureless_contrast (a monocular network has the fewest cues
    there; issue 11). Needs ``rgb``; without it w = 0."""
    textureless_contrast: float = 0.04
    """Luminance std (0..1) in the texture window at and above which a pixel counts as textured."""
    texture_window_frac: float = 0.02
    """Side of the texture window, fraction of the short side."""
    patch_px: float = 14.0
    """ViT patch size in network-input pixels; the map is computed on this grid then upsampled
    bilinearly (edge smoothing, flying pixels at depth edges). 0 = no smoothing."""
    network_short_side_px: float = 518.0
    """Network input's shorter side (DA-V2: 518)."""
    head_upsample: float = 4.0
    """Resolution the DPT head recovers over the patch grid (its finest fusion level is 4x; 1 = the raw
    1/14 token grid). Grid cells along the short side = network_short_side_px / patch_px * this."""
    void_depth_m: float = 3.0
    """Depth (m) the network reads where the simulator has no surface: a real camera always sees
    something (a wall, the floor), and the edge smoothing mixes it into the surfaces' silhouettes.
    0 = infinitely far (disparity 0, the output is the shift there)."""
    thin_kernel_frac: float = 0.0125
    """Width (fraction of the short side) below which structures are smeared into the background;
    DA-V2 keeps thin detail well, so only the thinnest (3 px at 240) are."""
    thin_strength: float = 0.5
    """How far (0..1, in disparity) a thin structure moves to the background behind it."""
    thin_rel_threshold: float = 0.02
    """A pixel is "thin" if morphological opening lowers its disparity by more than this fraction."""
    transparent_strength: float = 0.7
    """How far (0..1, in disparity) a transparent/reflective pixel moves to the depth behind it
    (shared notes ``mde.md``: planar or background depth where the object is)."""
    transparent_ring_px: int = 4
    """Width (px) of the ring around a transparent region used to fit its planar fill."""
    detail_std: float = 0.035
    """Std of a fine, spatially correlated multiplicative error on disparity that is frozen in the
    image: a network's error is a fixed function of its input, and a static camera's input is the
    same every frame where the scene is static (issue 11). Correlation length noise_corr_frac.
    With segment_scale_std, bias_field_amp and noise_std it sets the AbsRel (target 0.02-0.06,
    DA-V2-Large NYUv2 0.045); no published figure splits DA-V2's error by kind."""
    noise_std: float = 0.008
    """Std of the multiplicative, spatially correlated noise on disparity, fresh every frame."""
    noise_corr_frac: float = 0.015
    """Correlation length of the detail error and the noise (Gaussian sigma), fraction of the short side."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise MdeParamError(f.name, f"must be a finite number, got {v!r}")
            lo, hi = _RANGES.get(f.name, (0.0, _INF))
            if f.name in _POSITIVE and not v > 0:
                raise MdeParamError(f.name, f"must be > 0, got {v}")
            if not lo <= v <= hi:
                raise MdeParamError(
                    f.name, f"must be in [{lo:g}, {hi:g}], got {v}" if hi < _INF else f"must be >= {lo:g}, got {v}"
                )

    @staticmethod
    def ideal(*, scale_init: float = 2.5, shift_init: float = 0.3) -> MdeErrorParams:
        """Every effect off: the output is exactly ``scale_init / Z + shift_init`` on every frame."""
        return MdeErrorParams(
            scale_init=scale_init,
            shift_init=shift_init,
            log_scale_walk_std=0.0,
            shift_walk_std=0.0,
            flicker_log_scale_std=0.0,
            flicker_shift_std=0.0,
            jump_prob=0.0,
            gamma=1.0,
            near_bias_frac=0.0,
            segment_scale_std=0.0,
            bias_field_amp=0.0,
            detail_std=0.0,
            patch_px=0.0,
            void_depth_m=0.0,
            thin_strength=0.0,
            transparent_strength=0.0,
            noise_std=0.0,
        )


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


class SimulatedMde:
    """A seeded, stateful simulated relative-depth model; call ``reset()`` then ``predict()`` per frame."""

    def __init__(self, params: MdeErrorParams, *, seed: int, image_size: tuple[int, int] = (240, 320)) -> None:
        """Args:
        params: the error model.
        seed: seed of the numpy Generators; equal seeds give equal outputs for equal inputs.
        image_size: (H, W) of every depth map passed to ``predict``.
        """
        self.params = params
        self.seed = int(seed)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        if min(self.image_size) <= 0:
            raise ValueError(f"image_size must be positive, got {image_size}")
        self.reset()

    def reset(self) -> None:
        """Restart the temporal state (affine walk, bias-field drift) and the random streams."""
        p, (h, w) = self.params, self.image_size
        short = min(h, w)
        self._rng = np.random.default_rng(self.seed)
        # Own streams for the effects added with the profiles (flicker [seed, 1], segments
        # [seed, 2, id], detail [seed, 3]; redraws: FrozenErrors): the first stream's draws (walk,
        # jumps, wobble, noise) are the same whatever their parameters, which keeps `harsh` bit for bit.
        self._flicker_rng = np.random.default_rng([self.seed, 1])
        self._log_scale = math.log(p.scale_init)
        self._shift = p.shift_init
        self._frame = -1
        rho = math.exp(-1.0 / p.bias_field_tau_frames) if p.bias_field_tau_frames > 0 else 1.0
        bias_px, noise_px = p.bias_field_corr_frac * short, max(p.noise_corr_frac * short, 0.5)
        # bias field, detail error, segment gains (redraw_frozen); then the noise, from the same stream
        self._frozen = FrozenErrors(h, w, seed=self.seed, bias_px=bias_px, rho=rho, detail_px=noise_px, rng=self._rng)
        self._noise = SmoothField(h, w, noise_px, 0.0, self._rng)
        # Odd size: an even kernel's off-centre anchor makes cv2's erode+dilate shift by a pixel.
        # A square (not a disc) because cv2 runs rectangular morphology separably: ~10x faster.
        k = int(round(p.thin_kernel_frac * short)) | 1
        self._thin_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)) if k >= 3 else None
        self._texture_window = max(int(round(p.texture_window_frac * short)), 1)
        if p.patch_px > 0:
            cells = p.network_short_side_px / p.patch_px * p.head_upsample
            px_per_cell = short / cells
            self._grid = (max(int(round(w / px_per_cell)), 1), max(int(round(h / px_per_cell)), 1))
        else:
            self._grid = None
        self.last_state: MdeState | None = None

    # ----------------------------------------------------------------- temporal state
    def _step_affine(self) -> tuple[float, float, bool]:
        """One frame of the global affine map: (scale, shift, jumped).

        The slow part (Ornstein-Uhlenbeck walk of log(scale) and shift, plus rare jumps) is state;
        the flicker is drawn fresh for this frame and added to it without accumulating.
        """
        p = self.params
        rng = self._rng
        e_s, e_t, u, j_s, j_t = rng.standard_normal(), rng.standard_normal(), rng.random(), *rng.standard_normal(2)
        f_s, f_t = (float(x) for x in self._flicker_rng.standard_normal(2))  # python floats: see predict
        if self._frame == 0:  # frame 0 shows the initial scale and shift exactly
            return math.exp(self._log_scale), self._shift, False
        a = 1.0 / p.affine_reversion_frames if p.affine_reversion_frames > 0 else 0.0
        self._log_scale += -a * (self._log_scale - math.log(p.scale_init)) + p.log_scale_walk_std * e_s
        self._shift += -a * (self._shift - p.shift_init) + p.shift_walk_std * e_t
        jumped = bool(u < p.jump_prob)
        if jumped:
            self._log_scale += p.jump_log_scale_std * j_s
            self._shift += p.jump_shift_std * j_t
        self._shift = abs(self._shift)  # reflect at 0: the output must stay non-negative
        scale = math.exp(self._log_scale + p.flicker_log_scale_std * f_s)
        return scale, abs(self._shift + p.flicker_shift_std * f_t), jumped

    # ----------------------------------------------------------------- public
    def redraw_frozen(self) -> None:
        """The input image changed as a whole (the camera moved): new frozen errors from the next frame on.

        The bias field, the detail error and the per-segment error are the network's error as a
        function of its input, frozen while that input stands still; a moved camera changes every
        pixel of it, so they are drawn again, deterministically (``mde_effects.FrozenErrors``). The
        affine walk, flicker, jumps and noise go on untouched; ``reset()`` restores the first draw.
        """
        self._frozen.redraw()

    def predict(
        self,
        depth_gt_m: np.ndarray,
        *,
        seg: np.ndarray | None = None,
        transparent_mask: np.ndarray | None = None,
        behind_depth_m: np.ndarray | None = None,
        rgb: np.ndarray | None = None,
    ) -> np.ndarray:
        """Relative depth of one frame; advances the temporal state.

        Args:
            depth_gt_m: (H, W) ground-truth camera-z depth, metres; inf (or <= 0, NaN) = no surface.
            seg: optional (H, W) int segment ids (0 = no surface): which pixels count as thin
                structures, and the per-segment error.
            transparent_mask: optional (H, W) bool, pixels of transparent/reflective objects.
            behind_depth_m: optional (H, W) depth of the scene without those objects; if None the
                masked regions are filled with the plane fitted to the disparity around them.
            rgb: optional (H, W, 3) uint8 image of the frame: where it is texture-less.

        Returns:
            (H, W) float32 disparity-like relative depth, >= 0, larger = nearer, of order 0..10.
        """
        p = self.params
        z = np.asarray(depth_gt_m, dtype=np.float32)
        if z.shape != self.image_size:
            raise ValueError(f"depth_gt_m shape {z.shape} != image_size {self.image_size}")
        for name, arr in (("seg", seg), ("rgb", rgb)):
            if arr is not None and np.shape(arr)[:2] != z.shape:
                raise ValueError(f"{name} shape {np.shape(arr)} != image size {z.shape}")
        self._frame += 1
        scale, shift, jumped = self._step_affine()
        valid = np.isfinite(z) & (z > 0)
        void_d = 1.0 / p.void_depth_m if p.void_depth_m > 0 else 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(valid, 1.0 / z, np.float32(void_d)).astype(np.float32, copy=False)

        if transparent_mask is not None and p.transparent_strength > 0:
            mask = np.asarray(transparent_mask, dtype=bool)
            if mask.shape != z.shape:
                raise ValueError(f"transparent_mask shape {mask.shape} != image size {z.shape}")
            if mask.any():
                d = fill_transparent(
                    d, mask, behind_depth_m, strength=p.transparent_strength, ring_px=p.transparent_ring_px
                )
        if p.thin_strength > 0 and self._thin_kernel is not None:
            d = smear_thin(
                d,
                None if seg is None else np.asarray(seg),
                self._thin_kernel,
                strength=p.thin_strength,
                rel_threshold=p.thin_rel_threshold,
            )
        if p.gamma != 1.0:
            d_ref = 1.0 / p.gamma_ref_depth_m
            d = d / d_ref  # then in place: the same float32 operations without temporaries
            np.power(d, p.gamma, out=d)
            d *= d_ref
        if p.near_bias_frac > 0:
            d *= mde_effects.near_bias_factor(d, p.near_bias_frac, p.near_bias_ref_m, p.near_bias_decay_m)
        if p.segment_scale_std > 0 and seg is not None:
            gains = self._frozen.segment_gains(np.asarray(seg))
            d *= gain_factor(p.segment_scale_std * gains)
        bias_field = self._frozen.bias.sample(advance=self._frame > 0) if p.bias_field_amp > 0 else None
        if bias_field is not None:
            amp: float | np.ndarray = p.bias_field_amp
            if p.textureless_gain > 0 and rgb is not None:
                weight = textureless_weight(rgb, window_px=self._texture_window, contrast=p.textureless_contrast)
                amp = p.bias_field_amp * (1.0 + p.textureless_gain * weight)
            d *= gain_factor(amp * bias_field)
        if self._grid is not None:
            # The network sees the image on a coarse patch grid: area-average down, bilinear up.
            d = cv2.resize(
                cv2.resize(d, self._grid, interpolation=cv2.INTER_AREA),
                (z.shape[1], z.shape[0]),
                interpolation=cv2.INTER_LINEAR,
            )
        if p.detail_std > 0:
            d *= self._frozen.detail_gain(p.detail_std)
        if p.noise_std > 0:
            d *= gain_factor(p.noise_std * self._noise.sample(advance=True))
        if void_d > 0:
            # No surface reads one far value (after gamma), as a uniform backdrop does: the smoothing
            # above has already mixed it into the silhouettes next to it.
            ref = p.gamma_ref_depth_m
            d = np.where(valid, d, np.float32((void_d * ref) ** p.gamma / ref))
        # scale and shift are python floats, so this is float32 arithmetic (NEP 50), not float64.
        d *= scale
        d += shift
        out = np.maximum(d, 0.0, out=d)
        self.last_state = MdeState(frame_index=self._frame, scale=scale, shift=shift, jumped=jumped)
        return out
