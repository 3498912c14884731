"""Keypoint observations: pixel γ^i, visibility and observed metric depth o^i of each robot keypoint.

The KeypointSource stage of the data flow (docs/architecture.md) (kinematic projection). For keypoint i on link L
with offset p^i, FK gives ``x_i = T_base_L(q) p^i`` and the camera gives its pixel γ^i and its
depth z_i. Paper eq. observation takes o^i = z_i, but a link-frame origin lies on the joint axis,
inside the arm, centimetres behind the surface the pixel shows, while the paper also requires
o^i = Z(γ^i) (the metric depth at the keypoint pixel). So o^i here is the depth of the robot
surface hit by the ray through the keypoint's pixel (exact ray cast against the posed robot
meshes): γ^i itself, or the pixel centre rule 4 picks.

Visibility rule (all must hold), with ``A_i`` = the links of L's rigid group (links joined by
fixed joints) and of the rigid groups one movable joint away (``RobotModel.rigid_neighbours``):

1. γ^i lies in the image (``PinholeCamera.in_image``) and z_i > 0;
2. the ray through γ^i hits the robot, and the first part it hits is a link in ``A_i``
   (any other link in front means the keypoint is hidden by another part of the arm);
3. ``|z_i - depth_hit| <= rho_i + occlusion_tol_m``, where rho_i is the keypoint's enclosing
   radius: the largest distance from x_i to the surface of the links ``A_i`` (posed at the home
   configuration) along 64 rays from x_i (0 if x_i lies outside that surface). This rejects a hit on a neighbouring link (or a fold of
   its own link) that is far in front of the keypoint's own surface.

With ``rel_sampling="interior_nearest"`` (the default, ``rel_sampling`` module) a fourth rule
picks the pixel the measurement is read at:

4. some pixel centre within ``interior_radius_px`` of γ^i satisfies rules 2 and 3 itself and lies
   inside the silhouette (its (2e+1)² window, e = ``interior_erode_px``, shows the robot with no
   depth step: ``rel_sampling.InteriorPixelFinder``). The nearest such pixel is the keypoint's
   pixel: r is read there without interpolation, o^i is the surface depth along *its* ray and
   ``Observation.uv_px`` is that pixel centre (``uv_proj_px`` keeps γ^i). A keypoint with no such
   pixel (a sliver of its link, a point right at the outline) is not visible. Rules 1-3 still
   apply at γ^i, so rule 4 only ever removes keypoints. The rays through γ^i and through every
   keypoint's box of candidate pixels go to one batched cast per frame.

With ``rel_sampling="bilinear"`` rules 1-3 decide, o^i is the depth along the ray through γ^i, r
is interpolated at γ^i and ``uv_px`` is γ^i (kept so that numbers scored that way can be
reproduced).

Keypoints outside the image are simply not visible; NaN joint angles raise ValueError.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import trimesh

from ..core.camera import PinholeCamera
from ..core.types import Observation
from ..robot.keypoint_spec import KeypointSpec
from ..robot.model import RobotModel
from ..robot.raycast import MeshScene, add_robot, update_robot
from .rel_sampling import REL_SAMPLING, InteriorPixelFinder, RelSampling, sample_bilinear, sample_pixel
from .source import check_frame_inputs

_N_RHO_RAYS = 64


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _enclosing_radius(mesh: trimesh.Trimesh, point: np.ndarray) -> float:
    """Largest exit distance from ``point`` to ``mesh`` along a sphere of rays; 0 if outside.

    A ray whose first hit is an exit (face normal along the ray) starts inside; if fewer than
    half the rays start inside, the point is taken to be outside (or on) the surface."""
    dirs = _fibonacci_sphere(_N_RHO_RAYS)
    origins = np.tile(point, (len(dirs), 1))
    tri, ray, loc = mesh.ray.intersects_id(origins, dirs, multiple_hits=False, return_locations=True)
    if len(tri) == 0:
        return 0.0
    exits = np.einsum("ij,ij->i", mesh.face_normals[tri], dirs[ray]) > 0
    if exits.sum() < len(dirs) / 2:
        return 0.0
    return float(np.max(np.linalg.norm(loc[exits] - point, axis=1)))


class KeypointProjector:
    """Kinematic keypoint source: FK + camera projection + surface ray cast (see module doc)."""

    def __init__(
        self,
        robot: RobotModel,
        spec: tuple[KeypointSpec, ...],
        *,
        occlusion_tol_m: float = 0.02,
        rel_sampling: RelSampling = "interior_nearest",
        interior_radius_px: float = 3.0,
        interior_erode_px: int = 1,
        interior_edge_depth_m: float = 0.03,
    ) -> None:
        """
        Args:
            robot: the robot (its ``mesh_kind`` geometry is what the camera is assumed to see).
            spec: the M keypoints.
            occlusion_tol_m: slack of rule 3, metres. 2 cm covers the collision meshes being a
                slightly inflated hull of the visual ones (about 1 cm on the Panda) plus
                the polygonal approximation of the enclosing radius.
            rel_sampling: where and how r is read (module doc): ``"interior_nearest"`` or ``"bilinear"``.
            interior_radius_px: rule 4's search radius around γ^i, pixels (>= 1).
            interior_erode_px: rule 4's window half-width e, pixels (0: the pixel alone).
            interior_edge_depth_m: rule 4's largest depth span inside the window, metres.
        """
        if not spec:
            raise ValueError("keypoint spec is empty")
        if rel_sampling not in REL_SAMPLING:
            raise ValueError(f"rel_sampling must be one of {', '.join(REL_SAMPLING)}; got {rel_sampling!r}")
        for s in spec:
            if s.link not in robot.link_names:
                raise ValueError(f"keypoint {s.name!r}: unknown link {s.link!r}")
        if not occlusion_tol_m >= 0:
            raise ValueError(f"occlusion_tol_m must be >= 0, got {occlusion_tol_m}")
        self._robot = robot
        self._spec = tuple(spec)
        self._tol = float(occlusion_tol_m)
        self._sampling = rel_sampling
        self._finder = (
            InteriorPixelFinder(
                radius_px=interior_radius_px, erode_px=interior_erode_px, edge_depth_m=interior_edge_depth_m
            )
            if rel_sampling == "interior_nearest"
            else None
        )
        self._scene = MeshScene()
        add_robot(self._scene, robot, robot.home_q)
        names = self._scene.names
        self._allowed = np.array([[n in robot.rigid_neighbours(s.link) for n in names] for s in self._spec]).reshape(
            len(self._spec), len(names)
        )
        self._rho = self._enclosing_radii()

    def _enclosing_radii(self) -> np.ndarray:
        # From the collision meshes whatever is ray-cast: they are closed hulls around the visual
        # surface, while the visual COLLADA pieces are open shells whose inside cannot be told apart
        # from the outside (rho would be 0 and every keypoint inside them rejected).
        meshes = self._robot.link_meshes("collision")
        T = self._robot.fk(self._robot.home_q)
        pts = self._robot.keypoint_positions(self._robot.home_q, self._spec)
        rho = np.zeros(len(self._spec))
        cache: dict[frozenset[str], trimesh.Trimesh | None] = {}
        for i, s in enumerate(self._spec):
            # the allowed links, not only the own rigid group: a link origin often sits inside the
            # parent's joint housing (the Panda's link7 origin lies in link6's mesh)
            group = self._robot.rigid_neighbours(s.link)
            if group not in cache:
                parts = [meshes[n].copy().apply_transform(T[n]) for n in sorted(group) if n in meshes]
                cache[group] = trimesh.util.concatenate(parts) if parts else None
            if cache[group] is not None:
                rho[i] = _enclosing_radius(cache[group], pts[i])
        return rho

    @property
    def spec(self) -> tuple[KeypointSpec, ...]:
        """The M keypoints, in observation order."""
        return self._spec

    @property
    def rel_sampling(self) -> str:
        """Where and how r is read (module doc)."""
        return self._sampling

    @property
    def enclosing_radius_m(self) -> np.ndarray:
        """(M,) rho_i of visibility rule 3, metres."""
        return self._rho.copy()

    @property
    def depth_tolerance_m(self) -> np.ndarray:
        """(M,) rho_i + occlusion_tol_m: the allowed |z_i - surface depth| of rule 3."""
        return self._rho + self._tol

    def keypoints_base(self, q: npt.ArrayLike) -> np.ndarray:
        """(M, 3) keypoint positions x_i in the base frame at q (J,)."""
        return self._robot.keypoint_positions(self._robot.check_q(q).reshape(-1), self._spec)

    def observe(self, q: npt.ArrayLike, camera: PinholeCamera, depth_rel: np.ndarray | None = None) -> Observation:
        """One frame's keypoint observation.

        Args:
            q: (J,) joint values.
            camera: the camera of the frame.
            depth_rel: optional (H, W) relative depth map, read at each keypoint's pixel (``rel_sampling``).

        Returns:
            Observation with uv_proj_px γ^i (NaN behind the camera); uv_px the pixel the keypoint
            was read at: the chosen pixel centre where visible with ``"interior_nearest"``, γ^i
            otherwise; depth_m o^i = camera z of the robot surface along the ray through uv_px
            (NaN where that ray misses the robot or γ^i is outside the image); visible (module
            doc); rel = r at uv_px (NaN where not visible or no map).
        """
        q = check_frame_inputs(self._robot, q, camera, depth_rel)
        p = self._robot.keypoint_positions(q, self._spec)
        uv, z = camera.project(p)
        m = len(self._spec)
        in_img = camera.in_image(uv) & (z > 0)
        update_robot(self._scene, self._robot, q)
        uv_cast = np.where(in_img[:, None], uv, np.nan)
        if self._finder is not None:  # γ^i and every keypoint's box of pixel centres: one batched cast
            box = self._finder.box_pixels(uv_cast).reshape(-1, 2)
            box = np.where(camera.in_image(box)[:, None], box, np.nan)
            uv_cast = np.concatenate([uv_cast, box])
        depth_all, part_all = self._scene.cast_parts(camera, uv_cast)
        hit_depth, part = depth_all[:m], part_all[:m]
        hit = np.isfinite(hit_depth) & (part >= 0)
        own = hit & self._allowed[np.arange(m), np.maximum(part, 0)]
        tol = self._rho + self._tol
        with np.errstate(invalid="ignore"):
            near = np.abs(z - hit_depth) <= tol
        visible = in_img & own & near
        depth_m = np.where(hit, hit_depth, np.nan)
        uv_px = uv
        if self._finder is not None:
            px = self._finder.find(depth_all[m:].reshape(m, -1), part_all[m:].reshape(m, -1), uv, z, self._allowed, tol)
            visible &= px.found
            uv_px = np.where(visible[:, None], px.uv_px, uv)
            depth_m = np.where(visible, px.depth_m, depth_m)
        rel = np.full(m, np.nan)
        if depth_rel is not None and visible.any():
            read = sample_bilinear if self._finder is None else sample_pixel
            rel[visible] = read(depth_rel, uv_px[visible])
        return Observation(rel=rel, depth_m=depth_m, visible=visible, uv_px=uv_px, uv_proj_px=uv)


class RobotSurfaceSampler:
    """Dense kinematic observations: many pixels of the robot's own surface, not only M keypoints.

    A second KeypointSource. FK poses the robot meshes, a ray cast of the robot alone (every
    ``stride``-th pixel) gives the pixels that show the robot and the camera z of the surface
    there: metric depth from kinematics, with exact self-occlusion. Only *interior* pixels are kept
    (all pixels within ``erode_px`` also show the robot, at a depth within ``edge_depth_m``),
    because a depth model smooths silhouettes and depth steps over several pixels, so r at an edge
    mixes arm and background. ``num_samples`` of them are drawn at random (``rng``) each frame.

    Objects that are not part of the robot are unknown to it: a robot pixel hidden by an object
    (a grasped or passing object) still counts as robot. Each returned entry behaves like a
    keypoint (``visible`` True), so every estimator whose update takes a varying number of
    keypoints (the Kalman filters, the per-frame baselines) accepts the Observation as is; its
    entries are strongly spatially correlated, which a caller should reflect in Σo.
    """

    def __init__(
        self,
        robot: RobotModel,
        *,
        num_samples: int = 256,
        stride: int = 2,
        erode_px: float = 4.0,
        edge_depth_m: float = 0.03,
        depth_bins: int = 0,
        rng: np.random.Generator | int | None = 0,
    ) -> None:
        """
        Args:
            robot: the robot (its ``mesh_kind`` geometry is what the camera is assumed to see).
            num_samples: pixels per frame (fewer when fewer interior pixels exist).
            stride: ray-cast every ``stride``-th pixel row and column.
            erode_px: half-width (pixels) of the neighbourhood that must show the robot too.
            edge_depth_m: largest depth difference to a neighbour of an interior pixel (metres).
            depth_bins: 0: draw uniformly over the interior pixels; B > 0: split their depth range
                into B equal bins and draw up to num_samples / B from each, so the rare nearest and
                farthest parts of the arm (the leverage of scale against shift) are not outnumbered.
            rng: generator or seed of the per-frame draw (None: fresh OS entropy, not reproducible).
        """
        if num_samples < 1 or int(stride) < 1 or not erode_px >= 0 or not edge_depth_m > 0 or depth_bins < 0:
            raise ValueError(
                f"need num_samples >= 1, stride >= 1, erode_px >= 0, edge_depth_m > 0; got "
                f"{num_samples}, {stride}, {erode_px}, {edge_depth_m}"
            )
        self._robot = robot
        self._n = int(num_samples)
        self._stride = int(stride)
        self._k = int(np.ceil(erode_px / self._stride))
        self._edge = float(edge_depth_m)
        self._bins = int(depth_bins)
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self._scene = MeshScene()
        add_robot(self._scene, robot, robot.home_q)

    def interior_mask(self, depth_m: np.ndarray) -> np.ndarray:
        """(H', W') bool: grid cells on the robot whose (2k+1)² neighbourhood is robot at a close depth."""
        k = self._k
        hit = np.isfinite(depth_m)
        if k == 0:
            return hit
        h, w = depth_m.shape
        pad = np.pad(np.where(hit, depth_m, np.inf), k, constant_values=np.inf)
        lo = np.full((h, w), np.inf)
        hi = np.full((h, w), -np.inf)
        for dv in range(2 * k + 1):
            for du in range(2 * k + 1):
                win = pad[dv : dv + h, du : du + w]
                lo = np.minimum(lo, win)
                hi = np.maximum(hi, win)
        with np.errstate(invalid="ignore"):
            return hit & np.isfinite(hi) & (hi - lo <= self._edge)

    def _draw(self, idx: np.ndarray, z: np.ndarray) -> np.ndarray:
        if self._bins == 0:
            return self._rng.choice(idx, size=self._n, replace=False)
        edges = np.linspace(z.min(), z.max(), self._bins + 1)
        which = np.clip(np.searchsorted(edges, z, side="right") - 1, 0, self._bins - 1)
        per = self._n // self._bins
        out = [
            self._rng.choice(idx[which == b], size=min(per, int((which == b).sum())), replace=False)
            for b in range(self._bins)
        ]
        return np.concatenate(out)

    def observe(self, q: npt.ArrayLike, camera: PinholeCamera, depth_rel: np.ndarray | None = None) -> Observation:
        """Up to ``num_samples`` interior robot pixels of one frame.

        Returns:
            Observation with N entries: uv_px (N, 2) pixel centres, depth_m the robot surface's
            camera z there (exact), rel = r of those pixels (read without interpolation, like a
            keypoint's ``"interior_nearest"``; NaN without a map), visible all True.
            N = 0 when the robot is not in view.
        """
        q = check_frame_inputs(self._robot, q, camera, depth_rel)
        update_robot(self._scene, self._robot, q)
        hits = self._scene.render(camera, stride=self._stride)
        depth = hits.depth_m.astype(np.float64)
        idx = np.flatnonzero(self.interior_mask(depth).ravel())
        if idx.size > self._n:
            idx = np.sort(self._draw(idx, depth.ravel()[idx]))
        uv = hits.uv_px.reshape(-1, 2)[idx]
        z = depth.ravel()[idx]
        rel = np.full(idx.size, np.nan) if depth_rel is None else sample_pixel(depth_rel, uv)
        return Observation(rel=rel, depth_m=z, visible=np.ones(idx.size, dtype=bool), uv_px=uv)
