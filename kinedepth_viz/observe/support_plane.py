"""Support-plane observations: pixels of the table the robot stands on, with metric depth from geometry.

A third KeypointSource beside ``observe.keypoints.KeypointProjector`` and ``observe.keypoints.RobotSurfaceSampler``.
The robot's keypoints span a narrow band of depth, so the shift of a disparity regressor is poorly
determined and extrapolating to the rest of the scene is off. The plane the robot is mounted on is a
second measuring stick with a much wider depth range: with a calibrated camera (K, T_cam_base), the
metric depth of any pixel whose ray hits the plane z = ``top_z`` (robot base frame) is known in
closed form (ray / plane intersection), with no depth sensor and no segmentation.

**Assumption the user makes** (nothing here can check it): the robot stands on a visible, flat
plane z = ``top_z`` of its base frame, and that plane is free of other surfaces over the declared
base-frame rectangle ``region_xy_m`` (x0, x1, y0, y1), except for objects standing on it. Where the
assumption fails (the plane is hidden, tilted, or at another height, or the rectangle reaches past
its edge), the observations are wrong by the depth error of that failure; a plane-height error of
δ gives a depth error of δ / |cos| of the ray's angle to the plane normal at every sample.

Per frame (``SupportPlaneSampler.observe``):

1. every ``stride``-th pixel's ray is intersected with the plane (camera z of the hit = depth);
2. a hit is kept if it lies in the rectangle shrunk by ``edge_margin_m`` (the depth model smooths
   over the table edge) and, optionally, in the annulus ``min_radius_m`` <= |p_xy| <= ``max_radius_m``
   around the base;
3. pixels where the robot is in front of the plane (exact ray cast of the FK-posed robot meshes,
   as ``RobotSurfaceSampler`` does), dilated by ``robot_margin_px``, are dropped: there the pixel
   shows the robot, and near its silhouette the depth model mixes robot and table;
4. up to ``num_samples`` of the rest are drawn at random (``rng``) and r is sampled there;
5. optional robust pre-filter (``reject_k``): a per-frame least-squares fit of 1/o = a r + b on the
   samples, iterated, drops samples whose disparity residual exceeds ``reject_k`` robust standard
   deviations (1.4826 · MAD). Objects standing on the table look nearer than the plane (larger r),
   so their pixels are the outliers. No ground-truth segmentation is read.

The Observation always has ``num_samples`` entries (unused ones: NaN, not visible), so its length,
and a per-entry Σo, stay fixed from frame to frame. ``concat_observations`` joins it to the keypoints'.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..core.camera import PinholeCamera
from ..core.types import Observation
from ..robot.model import RobotModel
from ..robot.raycast import MeshScene, add_robot, update_robot
from .rel_sampling import sample_bilinear
from .source import check_frame_inputs

__all__ = ["SupportPlaneSampler", "concat_observations", "plane_depth"]


def plane_depth(camera: PinholeCamera, uv_px: npt.ArrayLike, top_z: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera z and base-frame point where each pixel's ray meets the plane z = ``top_z`` (base frame).

    Args:
        camera: the calibrated camera.
        uv_px: (N, 2) pixels.
        top_z: plane height in the base frame, metres.

    Returns:
        depth_m: (N,) camera-frame z of the intersection; NaN where the ray is parallel to the
            plane or meets it behind the camera.
        p_base: (N, 3) intersection points in the base frame (NaN where depth_m is NaN).
    """
    d_base = camera.rays_cam(uv_px) @ camera.T_base_cam[:3, :3].T  # camera z = 1 along each ray
    c = camera.position_base
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (float(top_z) - c[2]) / d_base[:, 2]
    ok = np.isfinite(t) & (t > 0)
    depth = np.where(ok, t, np.nan)
    return depth, c + depth[:, None] * d_base


def concat_observations(*obs: Observation) -> Observation:
    """One Observation holding the entries of several (keypoints first, then e.g. plane samples)."""
    if not obs:
        raise ValueError("need at least one observation")
    uv = [o.uv_px if o.uv_px is not None else np.full((o.num_keypoints, 2), np.nan) for o in obs]
    # γ^i where an input has it, the entry's own pixel elsewhere (Observation.uv_proj_px)
    proj = [o.uv_proj_px if o.uv_proj_px is not None else u for o, u in zip(obs, uv)]
    has_proj = any(o.uv_proj_px is not None for o in obs)
    return Observation(
        rel=np.concatenate([o.rel for o in obs]),
        depth_m=np.concatenate([o.depth_m for o in obs]),
        visible=np.concatenate([o.visible for o in obs]),
        uv_px=np.concatenate(uv),
        uv_proj_px=np.concatenate(proj) if has_proj else None,
    )


def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    """Binary dilation of a 2-D mask by a (2k+1)² square."""
    if k <= 0:
        return mask
    h, w = mask.shape
    pad = np.pad(mask, k, constant_values=False)
    out = np.zeros_like(mask)
    for dv in range(2 * k + 1):
        for du in range(2 * k + 1):
            out |= pad[dv : dv + h, du : du + w]
    return out


def robust_plane_inliers(rel: np.ndarray, depth_m: np.ndarray, k: float, *, iterations: int = 3) -> np.ndarray:
    """(N,) bool: samples whose disparity residual of a per-frame fit 1/o = a r + b is within k·1.4826·MAD.

    The fit is refitted on the inliers ``iterations`` times. Fewer than 3 finite samples: all kept.
    """
    d = 1.0 / depth_m
    keep = np.isfinite(rel) & np.isfinite(d)
    if keep.sum() < 3:
        return keep
    A = np.stack([rel, np.ones_like(rel)], axis=1)
    for _ in range(iterations):
        coef, *_ = np.linalg.lstsq(A[keep], d[keep], rcond=None)
        e = A @ coef - d
        e_in = e[keep]
        mad = 1.4826 * np.median(np.abs(e_in - np.median(e_in)))
        if not mad > 0:
            break
        new = np.isfinite(e) & (np.abs(e - np.median(e_in)) <= k * mad)
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    return keep


class SupportPlaneSampler:
    """Pixels of the support plane z = ``top_z`` around the robot, with their ray / plane depth.

    See the module docstring for the assumption (a visible plane z = ``top_z`` over
    ``region_xy_m``) and the per-frame steps.
    """

    def __init__(
        self,
        robot: RobotModel,
        *,
        top_z: float = 0.0,
        region_xy_m: tuple[float, float, float, float] = (-0.3, 1.0, -0.6, 0.6),
        edge_margin_m: float = 0.05,
        min_radius_m: float = 0.0,
        max_radius_m: float | None = None,
        num_samples: int = 256,
        stride: int = 4,
        robot_margin_px: float = 8.0,
        reject_k: float | None = 3.0,
        rng: np.random.Generator | int | None = 0,
    ) -> None:
        """
        Args:
            robot: the robot (its ``mesh_kind`` geometry is what the camera is assumed to see).
            top_z: height of the plane in the base frame, metres (the scenario's ``table.top_z``).
            region_xy_m: (x0, x1, y0, y1) base-frame rectangle where the plane is visible and free,
                metres (default: the default simulated table, 1.3 x 1.2 m centred at x = 0.35).
            edge_margin_m: the rectangle is shrunk by this on every side.
            min_radius_m, max_radius_m: annulus around the base origin (xy distance) to sample in;
                None: no outer limit.
            num_samples: entries per frame (fewer valid ones when fewer plane pixels exist).
            stride: test every ``stride``-th pixel row and column.
            robot_margin_px: pixels this close to the robot's silhouette (in front of the plane) are dropped.
            reject_k: robust pre-filter threshold in robust standard deviations; None: off.
            rng: generator or seed of the per-frame draw.
        """
        x0, x1, y0, y1 = (float(v) for v in region_xy_m)
        if not (x1 - x0 > 2 * edge_margin_m and y1 - y0 > 2 * edge_margin_m and edge_margin_m >= 0):
            raise ValueError(f"region_xy_m {region_xy_m} is empty after the edge margin {edge_margin_m}")
        if num_samples < 1 or int(stride) < 1 or not robot_margin_px >= 0 or not np.isfinite(top_z):
            raise ValueError(
                f"need num_samples >= 1, stride >= 1, robot_margin_px >= 0, finite top_z; got "
                f"{num_samples}, {stride}, {robot_margin_px}, {top_z}"
            )
        if min_radius_m < 0 or (max_radius_m is not None and not max_radius_m > min_radius_m):
            raise ValueError(f"need 0 <= min_radius_m < max_radius_m, got {min_radius_m}, {max_radius_m}")
        if reject_k is not None and not reject_k > 0:
            raise ValueError(f"reject_k must be None or > 0, got {reject_k}")
        self._robot = robot
        self.top_z = float(top_z)
        m = float(edge_margin_m)
        self._box = (x0 + m, x1 - m, y0 + m, y1 - m)
        self._rmin, self._rmax = float(min_radius_m), (None if max_radius_m is None else float(max_radius_m))
        self._n = int(num_samples)
        self._stride = int(stride)
        self._k = int(np.ceil(robot_margin_px / self._stride))
        self._reject_k = reject_k
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._scene = MeshScene()
        add_robot(self._scene, robot, robot.home_q)
        self._plane_cache: tuple | None = None

    @property
    def num_samples(self) -> int:
        """Entries of every Observation ``observe`` returns."""
        return self._n

    def _plane_grid(self, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(grid uv (H', W', 2), plane depth (H', W'), in-region mask (H', W')), cached per camera."""
        key = (camera.K.tobytes(), camera.T_cam_base.tobytes(), camera.width, camera.height)
        if self._plane_cache is not None and self._plane_cache[0] == key:
            return self._plane_cache[1]
        grid = camera.pixel_grid(self._stride)
        depth, p = plane_depth(camera, grid.reshape(-1, 2), self.top_z)
        x0, x1, y0, y1 = self._box
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(depth) & (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
            rad = np.hypot(p[:, 0], p[:, 1])
            ok &= rad >= self._rmin
            if self._rmax is not None:
                ok &= rad <= self._rmax
        out = (grid, depth.reshape(grid.shape[:2]), ok.reshape(grid.shape[:2]))
        self._plane_cache = (key, out)
        return out

    def plane_mask(self, q: npt.ArrayLike, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steps 1-3 of the module doc on the ``stride`` grid.

        Returns:
            uv_px (H', W', 2), plane depth_m (H', W') (NaN off the plane), usable (H', W') bool:
            in the region and not covered by (or within ``robot_margin_px`` of) the robot.
        """
        q = check_frame_inputs(self._robot, q, camera, None)
        grid, depth, ok = self._plane_grid(camera)
        update_robot(self._scene, self._robot, q)
        robot_z = self._scene.render(camera, stride=self._stride).depth_m
        with np.errstate(invalid="ignore"):
            covered = np.isfinite(robot_z) & ~(robot_z > depth)  # robot at or in front of the plane
        return grid, depth, ok & ~_dilate(covered, self._k)

    def observe(
        self,
        q: npt.ArrayLike,
        camera: PinholeCamera,
        depth_rel: np.ndarray | None = None,
        *,
        rng: np.random.Generator | None = None,
    ) -> Observation:
        """One frame's plane samples (``rng``: draw them with this generator instead of the sampler's own,
        e.g. one seeded per frame so that the draw does not depend on the order frames are visited).

        Returns:
            Observation with ``num_samples`` entries: uv_px pixel centres, depth_m the plane's camera z
            there (exact under the assumption), rel = r there (NaN without a map), visible True for the
            drawn samples that passed the pre-filter; padding entries are NaN and not visible.
        """
        check_frame_inputs(self._robot, q, camera, depth_rel)
        grid, depth, usable = self.plane_mask(q, camera)
        idx = np.flatnonzero(usable.ravel())
        if idx.size > self._n:
            idx = np.sort((self._rng if rng is None else rng).choice(idx, size=self._n, replace=False))
        k = idx.size
        uv = np.full((self._n, 2), np.nan)
        z = np.full(self._n, np.nan)
        rel = np.full(self._n, np.nan)
        vis = np.zeros(self._n, dtype=bool)
        uv[:k] = grid.reshape(-1, 2)[idx]
        z[:k] = depth.ravel()[idx]
        vis[:k] = True
        if depth_rel is not None and k:
            rel[:k] = sample_bilinear(depth_rel, uv[:k])
            if self._reject_k is not None:
                vis[:k] = robust_plane_inliers(rel[:k], z[:k], self._reject_k)
        return Observation(rel=rel, depth_m=z, visible=vis, uv_px=uv)
