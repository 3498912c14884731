"""Optional visual refinement of the kinematic keypoint pixels γ^i by pyramidal Lucas-Kanade flow.

Where it sits: between the KeypointSource (``observe.keypoints.KeypointProjector``) and the estimator
(docs/architecture.md). The paper tracks its keypoints visually (CoTracker); this package
normally projects them kinematically, which is exact only with an exact camera calibration.
:class:`LKKeypointTracker` follows the keypoints through the images with OpenCV's
``calcOpticalFlowPyrLK`` and :class:`RefinedKeypointProjector` wraps a ``KeypointProjector`` so
that r is sampled at the refined pixels.

Fusion of flow and kinematics, per keypoint and frame t (``LKKeypointTracker.step``):

1. Initial flow guess: the previous refined pixel moved by the kinematic motion
   Δ = γ_kin(t) - γ_kin(t-1) (``OPTFLOW_USE_INITIAL_FLOW``), so fast arm motion does not need
   the pyramid to find the displacement; zero motion where Δ is unknown.
2. Forward flow t-1 -> t, backward flow t -> t-1 from the result; the track is accepted when
   both succeed (OpenCV status, which includes the minimum-eigenvalue test that rejects
   textureless patches), the forward-backward error is <= ``fb_threshold_px``, the point stays
   in the image and lies within ``max_offset_px`` of γ_kin(t) (a track that wandered onto
   another object is dropped).
3. Accepted: γ = γ_flow + ``anchor_gain`` (γ_kin(t) - γ_flow), a slow pull towards the kinematic
   projection so that flow drift (which accumulates without bound) cannot run away; with gain g
   a constant offset between flow and kinematics decays as (1 - g)^t. Rejected, or not
   trackable (first frame, just entered the image, not visible): γ = γ_kin(t).

What this can and cannot fix: frame-to-frame flow carries whatever image point it starts on.
Started at a kinematic projection that is off by a calibration error, it keeps tracking that
wrong surface point (the offset persists, and anchor_gain > 0 pulls it back to the kinematic
projection anyway); it only corrects the *change* of the calibration error with pose. To
remove the offset the first-frame pixels must come from elsewhere (``reset(uv_init_px=...)``,
e.g. keypoints clicked by hand in the first image as in the paper). ``benchmarks/tracking.py``
measures both.

Measured (``benchmarks/tracking.py``, default scenario, seeds 0-5, 90 frames, 1 deg + 1 cm
extrinsic error, defaults here): refinement does **not** help on the simulated arm. Mean pixel
error against the true projection is 3.9 px for the kinematic projection and 6.2 px refined
(5.0 px with anchor_gain 0.05; 4.8 px even when started on the true pixels, whose error grows
from 1.6 px in the first quarter of the sequence to 6.4 px in the last). The rendered arm is
flat-shaded with no surface texture, so a 21 px window is dominated by the silhouette and the
static background and the track drifts; the forward-backward check accepts ~97% of these
tracks because the drift is consistent in both directions. Keypoint depth errors of kf and
kf_disparity grow accordingly. A real arm with texture or markers may behave differently;
this is not measured here.

Meaning of o^i for a refined pixel (``RefinedKeypointProjector``): o^i stays the kinematic
surface depth of the keypoint (``KeypointProjector``'s ray cast at its pixel), because it is the
metric measurement the kinematics provides; the refinement only changes where r is sampled, i.e.
it is the better guess of where that surface point appears in the image. The tracker follows
γ_kin (``Observation.uv_proj_px``); with the projector's ``"interior_nearest"`` sampling the pixel
r is read at is the projector's chosen pixel moved by the same correction γ - γ_kin, rounded to a
pixel centre and read without interpolation; with ``"bilinear"`` it is γ, interpolated.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from ..core.camera import PinholeCamera
from ..core.types import Observation
from .keypoints import KeypointProjector
from .rel_sampling import sample_bilinear, sample_pixel

__all__ = ["LKKeypointTracker", "RefinedKeypointProjector"]


def _to_gray(image: npt.ArrayLike) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img.astype(np.uint8, copy=False)), cv2.COLOR_RGB2GRAY)
    elif img.ndim != 2:
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {img.shape}")
    return np.ascontiguousarray(img.astype(np.uint8, copy=False))


def _inside(uv: np.ndarray, width: int, height: int, margin: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= margin)
            & (uv[:, 0] <= width - 1 - margin)
            & (uv[:, 1] >= margin)
            & (uv[:, 1] <= height - 1 - margin)
        )


class LKKeypointTracker:
    """Pyramidal Lucas-Kanade tracking of M keypoints, fused with their kinematic projection.

    Call :meth:`reset` at the start of a sequence, then :meth:`step` once per frame in order.
    Deterministic: the same images and predictions give the same output.
    """

    def __init__(
        self,
        *,
        win_size: int = 21,
        max_level: int = 3,
        fb_threshold_px: float = 1.0,
        max_offset_px: float = 20.0,
        anchor_gain: float = 0.0,
        border_px: float = 2.0,
        min_eig_threshold: float = 1e-4,
        max_iterations: int = 30,
        epsilon_px: float = 0.01,
    ) -> None:
        """
        Args:
            win_size: side of the square LK window, pixels (odd, >= 3).
            max_level: number of pyramid levels above the full image (0: no pyramid).
            fb_threshold_px: largest forward-backward error of an accepted track, pixels.
            max_offset_px: largest distance of an accepted track from the kinematic projection.
            anchor_gain: g in [0, 1], the per-frame pull of an accepted track towards the
                kinematic projection (0: pure flow, 1: pure kinematics). See module doc.
            border_px: a track closer than this to the image edge is dropped (its window would be
                mostly outside the image).
            min_eig_threshold: OpenCV's minimum-eigenvalue test of the window's gradient matrix
                (divided by the window area): below it a patch is too uniform to track.
            max_iterations: LK iterations per pyramid level.
            epsilon_px: LK stops when an iteration moves the point by less than this.
        """
        if int(win_size) < 3 or int(win_size) % 2 == 0:
            raise ValueError(f"win_size must be odd and >= 3, got {win_size}")
        if int(max_level) < 0 or not fb_threshold_px > 0 or not max_offset_px > 0:
            raise ValueError(
                f"need max_level >= 0, fb_threshold_px > 0, max_offset_px > 0; got {max_level}, "
                f"{fb_threshold_px}, {max_offset_px}"
            )
        if not 0.0 <= anchor_gain <= 1.0 or not border_px >= 0 or not min_eig_threshold >= 0:
            raise ValueError(
                f"need anchor_gain in [0, 1], border_px >= 0, min_eig_threshold >= 0; got {anchor_gain}, "
                f"{border_px}, {min_eig_threshold}"
            )
        self.win_size = int(win_size)
        self.max_level = int(max_level)
        self.fb_threshold_px = float(fb_threshold_px)
        self.max_offset_px = float(max_offset_px)
        self.anchor_gain = float(anchor_gain)
        self.border_px = float(border_px)
        self.min_eig_threshold = float(min_eig_threshold)
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(max_iterations), float(epsilon_px))
        self.reset()

    def reset(self, uv_init_px: npt.ArrayLike | None = None) -> None:
        """Forget the sequence.

        Args:
            uv_init_px: optional (M, 2) pixels to use in the first frame instead of the kinematic
                prediction (e.g. hand-annotated keypoints); NaN rows fall back to the prediction.
        """
        self._prev_gray: np.ndarray | None = None
        self._prev_uv: np.ndarray | None = None
        self._prev_pred: np.ndarray | None = None
        self._init = None if uv_init_px is None else np.asarray(uv_init_px, dtype=np.float64).reshape(-1, 2).copy()
        self.last_fb_error_px: np.ndarray | None = None
        """(M,) forward-backward error of the last step (NaN where not tracked), for diagnostics."""

    def _flow(self, a: np.ndarray, b: np.ndarray, p: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out, status, _ = cv2.calcOpticalFlowPyrLK(
            a,
            b,
            p.astype(np.float32).reshape(-1, 1, 2),
            guess.astype(np.float32).reshape(-1, 1, 2).copy(),
            winSize=(self.win_size, self.win_size),
            maxLevel=self.max_level,
            criteria=self._criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            minEigThreshold=self.min_eig_threshold,
        )
        return out.reshape(-1, 2).astype(np.float64), status.reshape(-1).astype(bool)

    def step(
        self, rgb: npt.ArrayLike, uv_predicted: npt.ArrayLike, *, trackable: npt.ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Refine one frame's keypoint pixels.

        Args:
            rgb: (H, W, 3) uint8 RGB (or (H, W) grey) image of this frame.
            uv_predicted: (M, 2) kinematic projection γ_kin(t); NaN rows (behind the camera) are
                passed through as NaN.
            trackable: optional (M,) bool; False (e.g. the keypoint is hidden by another part of
                the arm, so its window shows the occluder) resets that keypoint to γ_kin(t).

        Returns:
            uv_refined: (M, 2) float64 pixels (γ_kin where not tracked).
            ok: (M,) bool, True where the flow track was accepted (module doc, step 2).
        """
        gray = _to_gray(rgb)
        pred = np.asarray(uv_predicted, dtype=np.float64)
        if pred.ndim != 2 or pred.shape[1] != 2:
            raise ValueError(f"uv_predicted must have shape (M, 2), got {pred.shape}")
        m = pred.shape[0]
        track_mask = np.ones(m, dtype=bool) if trackable is None else np.asarray(trackable, dtype=bool).reshape(-1)
        if track_mask.shape != (m,):
            raise ValueError(f"trackable must have shape ({m},), got {track_mask.shape}")
        h, w = gray.shape
        first = self._prev_gray is None
        if not first and (self._prev_gray.shape != gray.shape or self._prev_uv.shape != pred.shape):
            raise ValueError(
                f"image {gray.shape} / keypoints {pred.shape} changed from {self._prev_gray.shape} / "
                f"{self._prev_uv.shape} without reset()"
            )
        refined = pred.copy()
        ok = np.zeros(m, dtype=bool)
        fb = np.full(m, np.nan)
        if first:
            if self._init is not None:
                if self._init.shape != pred.shape:
                    raise ValueError(f"uv_init_px has shape {self._init.shape}, expected {pred.shape}")
                use = np.isfinite(self._init).all(axis=1) & np.isfinite(pred).all(axis=1)
                refined[use] = self._init[use]
        else:
            prev_uv = self._prev_uv
            src = _inside(prev_uv, w, h, self.border_px) & track_mask & np.isfinite(pred).all(axis=1)
            if src.any():
                delta = pred - self._prev_pred
                delta[~np.isfinite(delta).all(axis=1)] = 0.0  # no kinematic motion known: guess none
                p0 = prev_uv[src]
                p1, st_f = self._flow(self._prev_gray, gray, p0, p0 + delta[src])
                p0_back, st_b = self._flow(gray, self._prev_gray, p1, p0)
                err_fb = np.linalg.norm(p0_back - p0, axis=1)
                with np.errstate(invalid="ignore"):
                    good = (
                        st_f
                        & st_b
                        & (err_fb <= self.fb_threshold_px)
                        & _inside(p1, w, h, self.border_px)
                        & (np.linalg.norm(p1 - pred[src], axis=1) <= self.max_offset_px)
                    )
                idx = np.flatnonzero(src)
                fb[idx] = err_fb
                ok[idx] = good
                acc = idx[good]
                p1g = p1[good]
                refined[acc] = p1g + self.anchor_gain * (pred[acc] - p1g)
        self.last_fb_error_px = fb
        self._prev_gray = gray
        self._prev_uv = refined.copy()
        self._prev_pred = pred.copy()
        return refined, ok


class RefinedKeypointProjector:
    """A ``KeypointProjector`` whose pixels are refined by an :class:`LKKeypointTracker`.

    ``observe`` takes the frame's image as well. The returned Observation has uv_proj_px = the
    refined pixels γ, uv_px = the pixels r is read at (module doc), rel = r sampled there,
    depth_m = the kinematic surface depth o^i unchanged (module doc), and visible = the
    projector's visibility, restricted to uv_px inside the image. Call :meth:`reset` at the start
    of every sequence.
    """

    def __init__(self, projector: KeypointProjector, tracker: LKKeypointTracker) -> None:
        self.projector = projector
        self.tracker = tracker
        self.last_ok: np.ndarray | None = None
        """(M,) bool: the tracker's ``ok`` of the last observation."""

    @property
    def spec(self):  # -> tuple[KeypointSpec, ...]
        """The M keypoints, in observation order."""
        return self.projector.spec

    def reset(self, uv_init_px: npt.ArrayLike | None = None) -> None:
        """Start a new sequence (see ``LKKeypointTracker.reset``)."""
        self.tracker.reset(uv_init_px)
        self.last_ok = None

    def refine(
        self, obs: Observation, camera: PinholeCamera, rgb: npt.ArrayLike, depth_rel: np.ndarray | None = None
    ) -> Observation:
        """Refine an Observation already produced by the projector for this frame."""
        if obs.uv_px is None:
            raise ValueError("the observation has no uv_px to refine")
        if np.shape(rgb)[:2] != (camera.height, camera.width):
            raise ValueError(f"rgb shape {np.shape(rgb)} != camera size {(camera.height, camera.width)}")
        uv_kin = obs.uv_px if obs.uv_proj_px is None else obs.uv_proj_px
        uv, ok = self.tracker.step(rgb, uv_kin, trackable=obs.visible)
        self.last_ok = ok
        nearest = self.projector.rel_sampling == "interior_nearest"
        if nearest:  # the chosen pixel, moved by the tracker's correction (exactly 0 where not refined)
            with np.errstate(invalid="ignore"):
                shift = np.where(np.isfinite(uv - uv_kin), uv - uv_kin, 0.0)
            uv_read = np.where(obs.visible[:, None], np.floor(obs.uv_px + shift + 0.5), uv)
        else:
            uv_read = uv
        visible = obs.visible & camera.in_image(uv_read)
        rel = np.full(obs.num_keypoints, np.nan)
        if depth_rel is not None and visible.any():
            rel[visible] = (sample_pixel if nearest else sample_bilinear)(depth_rel, uv_read[visible])
        return Observation(rel=rel, depth_m=obs.depth_m, visible=visible, uv_px=uv_read, uv_proj_px=uv)

    def observe(
        self, q: npt.ArrayLike, camera: PinholeCamera, depth_rel: np.ndarray | None = None, *, rgb: npt.ArrayLike
    ) -> Observation:
        """One frame's keypoint observation with refined pixels (``KeypointProjector.observe`` + rgb).

        Args:
            q: (J,) joint values.
            camera: the (believed) camera of the frame.
            depth_rel: optional (H, W) relative depth map, read at the refined pixels (class doc).
            rgb: (H, W, 3) uint8 image of the frame, which the tracker follows.
        """
        obs = self.projector.observe(q, camera, depth_rel)  # checks the inputs
        return self.refine(obs, camera, rgb, depth_rel)
