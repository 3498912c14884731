"""Data passed between the stages of the pipeline (docs/architecture.md).

Every type is a frozen dataclass; arrays are numpy (float64 for geometry and estimates, float32
for images of depth). Shapes are checked once, here, at construction.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from .camera import PinholeCamera
from .limits import check_keypoint_count

if TYPE_CHECKING:
    from .anchoring import AnchorFit


def _vector(x: npt.ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    return arr


@dataclasses.dataclass(frozen=True)
class Frame:
    """One time step from a FrameSource (recording replay, simulator or live camera)."""

    index: int
    """Frame number within its source, from 0."""
    t: float
    """Timestamp in seconds from the start of the source."""
    rgb: np.ndarray
    """(H, W, 3) uint8 colour image."""
    q: np.ndarray
    """(J,) float64 actuated joint angles in the robot's actuated-joint order (rad, or m for prismatic)."""
    camera: PinholeCamera
    """Intrinsics and extrinsics of the image."""
    depth_rel: np.ndarray | None = None
    """(H, W) float32 relative depth (affine-invariant disparity, larger = nearer), if known."""
    depth_gt_m: np.ndarray | None = None
    """(H, W) float32 ground-truth metric depth (camera z, metres; inf where nothing), if known."""
    seg: np.ndarray | None = None
    """(H, W) int32 segmentation ids (meaning given by the source's metadata), if known."""

    def __post_init__(self) -> None:
        h, w = self.camera.height, self.camera.width
        rgb = np.asarray(self.rgb)
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"frame {self.index}: rgb must be ({h}, {w}, 3) uint8, got {rgb.shape} {rgb.dtype}")
        object.__setattr__(self, "q", _vector(self.q, "q"))
        for name in ("depth_rel", "depth_gt_m", "seg"):
            arr = getattr(self, name)
            if arr is not None and np.shape(arr) != (h, w):
                raise ValueError(f"frame {self.index}: {name} must have shape ({h}, {w}), got {np.shape(arr)}")


@dataclasses.dataclass(frozen=True)
class Observation:
    """The robot's measurements of one frame at its M keypoints (paper eq. observation).

    Entries whose ``rel`` or ``depth_m`` is not finite, or that are not visible, are not used
    by any estimator (``valid``); the arrays keep all M keypoints so indices stay stable.
    """

    rel: np.ndarray
    """(M,) relative depth r sampled at each entry's pixel ``uv_px``."""
    depth_m: np.ndarray
    """(M,) observed metric depth o^i in metres: camera z of the robot surface seen at ``uv_px``."""
    visible: np.ndarray | None = None
    """(M,) bool: keypoint in the image and not hidden by another part. None: all visible."""
    uv_px: np.ndarray | None = None
    """(M, 2) float64 pixel (u, v) of each entry where r and o^i were read, if known: for a
    ``KeypointProjector`` keypoint the chosen pixel centre near γ^i (its ``rel_sampling``), or γ^i."""
    uv_proj_px: np.ndarray | None = None
    """(M, 2) float64 raw kinematic projections γ^i of the keypoints, if known (``KeypointProjector``
    sets it); None: ``uv_px`` is γ^i, or the entries are no keypoints."""
    anchor: AnchorFit | None = None
    """This frame's alignment to the static reference (``core.anchoring``), set by
    ``observe.sources.ObservationSources(anchor=True)`` for ``core.estimators.anchored.AnchoredEstimator``;
    None otherwise."""
    weight: np.ndarray | None = None
    """(M,) positive weight of each entry in the fit: its observation noise is Σo_i / w_i (a full Σo: the
    same diagonal, the added part independent; ``estimators.base.weighted_noise``). Honoured by the Kalman updates (``kf``, ``kf_disparity``, ``hybrid``,
    and these wrapped by ``anchored``); the LSTM and the per-frame baselines ignore it. None: all 1 (the
    paper's equal weights; every estimator then runs exactly as without the field)."""

    def __post_init__(self) -> None:
        check_keypoint_count(np.size(self.rel))
        rel = _vector(self.rel, "rel")
        depth = _vector(self.depth_m, "depth_m")
        if rel.shape != depth.shape:
            raise ValueError(f"rel {rel.shape} and depth_m {depth.shape} must have the same shape")
        m = rel.shape[0]
        visible = np.ones(m, dtype=bool) if self.visible is None else np.asarray(self.visible, dtype=bool)
        if visible.shape != (m,):
            raise ValueError(f"visible must have shape ({m},), got {visible.shape}")
        object.__setattr__(self, "rel", rel)
        object.__setattr__(self, "depth_m", depth)
        object.__setattr__(self, "visible", visible)
        if self.uv_px is not None:
            uv = np.asarray(self.uv_px, dtype=np.float64)
            if uv.shape != (m, 2):
                raise ValueError(f"uv_px must have shape ({m}, 2), got {uv.shape}")
            object.__setattr__(self, "uv_px", uv)
        if self.uv_proj_px is not None:
            uv = np.asarray(self.uv_proj_px, dtype=np.float64)
            if uv.shape != (m, 2):
                raise ValueError(f"uv_proj_px must have shape ({m}, 2), got {uv.shape}")
            object.__setattr__(self, "uv_proj_px", uv)
        if self.weight is not None:
            w = np.asarray(self.weight, dtype=np.float64)
            if w.shape != (m,) or not (np.all(np.isfinite(w)) and np.all(w > 0)):
                raise ValueError(f"weight must be ({m},) finite and > 0, got shape {w.shape}")
            object.__setattr__(self, "weight", w)

    @property
    def num_keypoints(self) -> int:
        """M, the number of keypoints (visible or not)."""
        return self.rel.shape[0]

    @property
    def valid(self) -> np.ndarray:
        """(M,) bool: visible, finite r and finite positive o^i. Only these enter an estimator."""
        with np.errstate(invalid="ignore"):
            return self.visible & np.isfinite(self.rel) & np.isfinite(self.depth_m) & (self.depth_m > 0)


@dataclasses.dataclass(frozen=True)
class BetaEstimate:
    """The estimate of the regressor parameters β after one step."""

    mean: np.ndarray
    """(P,) float64 β, in the order of the regressor family (poly2: [β2, β1, β0])."""
    cov: np.ndarray
    """(P, P) float64 covariance of β (for the LSTM: see its docs for how it is obtained)."""
    family: str = "poly2"
    """Name of the regressor family β belongs to (see ``core.regressors.registry.get_regressor``)."""
    nis: float | None = None
    """Normalised innovation squared yᵀ S⁻¹ y of this step's update, if an update ran."""
    num_used: int = 0
    """Number of keypoints that entered this step's update."""

    def __post_init__(self) -> None:
        mean = _vector(self.mean, "mean")
        cov = np.asarray(self.cov, dtype=np.float64)
        if cov.shape != (mean.shape[0], mean.shape[0]):
            raise ValueError(f"cov must have shape ({mean.shape[0]}, {mean.shape[0]}), got {cov.shape}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)

    @property
    def std(self) -> np.ndarray:
        """(P,) marginal standard deviations of β."""
        return np.sqrt(np.clip(np.diag(self.cov), 0.0, None))
