"""The app's measuring maths: a pixel's metric depth ± σ, its 3D point, and the distance between two (no viser).

A pick is a full-resolution pixel (u, v), not a 3D point: each frame re-lifts it with that frame's β, so a
readout or a ruler follows the filter as it converges. Uncertainty comes from β's covariance Σβ only (as
``core.pipeline.metric_depth``'s σ map): Z = f(r, β) has σ_Z² = J Σβ Jᵀ with J = ∂f/∂β at the pixel's r.

The distance between two picks is D = |p₁ - p₂| with p_i = Z_i R k_i + t (k_i = K⁻¹[u_i, v_i, 1], R, t the
camera pose). Both depths come from the same β, so their errors are correlated: σ_D² = g Σβ gᵀ with
g = e·(R k₁) J₁ - e·(R k₂) J₂ and e = (p₁ - p₂) / D (first order). Adding the two σ_Z in quadrature would
ignore that a common scale error moves both points together (it over- or under-states σ_D).

Picking: ``pick_cloud`` finds the cloud point a click ray passes nearest (within an angle), front-most first;
``pick_image`` intersects a click ray with the camera's image plane at a given depth (the frustum's image)
and projects the hit back to a pixel.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from ..core.regressors.registry import get_regressor
from ..core.types import BetaEstimate

NO_DEPTH = "no depth here"
"""What a readout says for a pick with no metric depth (the void, off the image, before the first frame)."""

PICK_ANGLE_RAD = math.radians(1.0)
"""A click ray picks a cloud point within this angle of it (seen from the ray's origin)."""


@dataclasses.dataclass(frozen=True)
class PixelReadout:
    """What one picked pixel reads in one frame."""

    uv: tuple[int, int]
    """Full-resolution pixel (u right, v down)."""
    rel: float
    """The depth model's relative depth r there."""
    depth_m: float
    """Metric depth Z = f(r, β) (camera z, m)."""
    sigma_m: float
    """σ of Z from Σβ (m)."""
    point_base: np.ndarray
    """(3,) the pixel back-projected with Z, base frame (m)."""
    jacobian: np.ndarray
    """(P,) ∂Z/∂β at r (for distances)."""
    gt_m: float | None = None
    """Ground-truth depth there (None: no GT, or no finite GT at this pixel)."""

    @property
    def error_m(self) -> float | None:
        """Z - GT (None without GT)."""
        return None if self.gt_m is None else self.depth_m - self.gt_m


@dataclasses.dataclass(frozen=True)
class Distance:
    """A ruler's reading: the 3D distance between two picks."""

    distance_m: float
    sigma_m: float
    gt_m: float | None = None
    """Distance between the two pixels back-projected with GT depth (None: no GT at either)."""


def depth_jacobian(rel: float, estimate: BetaEstimate) -> tuple[float, np.ndarray]:
    """(Z, ∂Z/∂β) at one relative depth for ``estimate``'s family."""
    reg = get_regressor(estimate.family)
    r = np.asarray([float(rel)], dtype=np.float64)
    with np.errstate(all="ignore"):
        z = float(np.asarray(reg.apply(r, estimate.mean)).reshape(-1)[0])
        J = np.asarray(reg.design(r) if reg.is_linear else reg.jacobian(r, estimate.mean), dtype=np.float64)
    return z, J.reshape(-1)


def read_pixel(
    uv: tuple[float, float],
    rel_map: npt.ArrayLike | None,
    estimate: BetaEstimate | None,
    camera: Any,
    gt_map: npt.ArrayLike | None = None,
) -> PixelReadout | None:
    """The readout of pixel ``uv`` (rounded to the nearest pixel centre), or None: no depth here.

    Args:
        uv: pixel (u, v), full resolution.
        rel_map: (H, W) relative depth of the frame (None: no frame yet).
        estimate: the β in use (None: the estimator has no estimate yet).
        camera: ``core.camera.PinholeCamera`` of the frame.
        gt_map: (H, W) ground-truth depth, or None.

    Returns:
        None when the pixel is off the image, has no finite r, or maps to no positive finite depth.
    """
    if rel_map is None or estimate is None:
        return None
    try:
        u, v = (int(round(float(x))) for x in uv)
    except (TypeError, ValueError, OverflowError):
        return None
    rel = np.asarray(rel_map)
    h, w = rel.shape[:2]
    if not (0 <= u < w and 0 <= v < h):
        return None
    r = float(rel[v, u])
    if not math.isfinite(r):
        return None
    z, J = depth_jacobian(r, estimate)
    if not (math.isfinite(z) and z > 0 and np.all(np.isfinite(J))):
        return None
    var = float(J @ estimate.cov @ J)
    p = np.asarray(camera.backproject(np.array([[u, v]], dtype=np.float64), np.array([z])), dtype=np.float64)[0]
    gt = None
    if gt_map is not None:
        g = float(np.asarray(gt_map)[v, u])
        gt = g if math.isfinite(g) and g > 0 else None
    return PixelReadout((u, v), r, z, math.sqrt(max(var, 0.0)), p, J, gt)


def distance(a: PixelReadout, b: PixelReadout, camera: Any, estimate: BetaEstimate) -> Distance:
    """|p_a - p_b| with its σ from Σβ through both back-projections (module docstring), and the GT distance."""
    d = a.point_base - b.point_base
    D = float(np.linalg.norm(d))
    R = np.asarray(camera.T_base_cam, dtype=np.float64)[:3, :3]
    ka = R @ camera.rays_cam(np.array([a.uv], dtype=np.float64))[0]
    kb = R @ camera.rays_cam(np.array([b.uv], dtype=np.float64))[0]
    if D > 0:
        e = d / D
        g = float(e @ ka) * a.jacobian - float(e @ kb) * b.jacobian
        sigma = math.sqrt(max(float(g @ estimate.cov @ g), 0.0))
    else:  # the same pixel twice: D = 0 whatever β is
        sigma = 0.0
    gt = None
    if a.gt_m is not None and b.gt_m is not None:
        gt = float(np.linalg.norm(a.gt_m * ka - b.gt_m * kb))
    return Distance(D, sigma, gt)


def read_picks(
    picks: tuple[tuple[int, int], ...],
    mode: str,
    rel_map: np.ndarray,
    gt_map: np.ndarray | None,
    estimate: BetaEstimate | None,
    camera: Any,
) -> tuple[tuple[PixelReadout | None, ...], Distance | None]:
    """Every pick read with this frame's β (``read_pixel``), and in ``"ruler"`` mode the distance of two picks
    that both have depth (else None)."""
    reads = tuple(read_pixel(uv, rel_map, estimate, camera, gt_map) for uv in picks)
    dist = None
    if mode == "ruler" and len(reads) == 2 and reads[0] is not None and reads[1] is not None:
        dist = distance(reads[0], reads[1], camera, estimate)
    return reads, dist


def pick_cloud(
    origin: npt.ArrayLike,
    direction: npt.ArrayLike,
    points: np.ndarray | None,
    *,
    radius_m: float = 0.0,
    max_angle: float = PICK_ANGLE_RAD,
) -> int | None:
    """Index of the cloud point a click ray hits: the front-most point whose splat (``radius_m``) the ray
    passes through; failing that, the point nearest the ray within ``max_angle`` (seen from ``origin``) on the
    front-most surface there; None if none is (the void) or the cloud is empty."""
    if points is None or len(points) == 0:
        return None
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    dvec = np.asarray(direction, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(dvec))
    if not (np.all(np.isfinite(o)) and math.isfinite(n) and n > 0):
        return None
    dvec = dvec / n
    rel = np.asarray(points, dtype=np.float64) - o
    t = rel @ dvec
    perp = np.linalg.norm(rel - t[:, None] * dvec, axis=1)
    hit = np.flatnonzero((t > 0) & (perp <= radius_m))
    if hit.size:
        return int(hit[np.argmin(t[hit])])
    with np.errstate(divide="ignore", invalid="ignore"):
        ang = np.where(t > 0, perp / t, np.inf)
    ok = ang <= math.tan(max_angle)
    if not ok.any():
        return None
    # The front surface (within 2 cm + 3 % of the nearest candidate), then the point closest to the ray on it.
    idx = np.flatnonzero(ok)
    front = idx[t[idx] <= t[idx].min() * 1.03 + 0.02]
    return int(front[np.argmin(ang[front])])


def pick_image(origin: npt.ArrayLike, direction: npt.ArrayLike, camera: Any, plane_depth_m: float) -> tuple | None:
    """The pixel (u, v) (floats) where a click ray crosses the camera's image plane z_cam = ``plane_depth_m``
    (where the frustum draws the frame), None if it misses the image or goes away from the plane."""
    o = camera.to_camera(np.asarray(origin, dtype=np.float64).reshape(1, 3))[0]
    R = np.asarray(camera.T_cam_base, dtype=np.float64)[:3, :3]
    d = R @ np.asarray(direction, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))) or abs(d[2]) < 1e-12:
        return None
    s = (plane_depth_m - o[2]) / d[2]
    if s <= 0:
        return None
    p = o + s * d
    K = camera.K
    u = K[0, 0] * p[0] / p[2] + K[0, 1] * p[1] / p[2] + K[0, 2]
    v = K[1, 1] * p[1] / p[2] + K[1, 2]
    if not (-0.5 <= u < camera.width - 0.5 and -0.5 <= v < camera.height - 0.5):
        return None
    return float(u), float(v)


def readout_markdown(r: PixelReadout | None, *, frame: int | None = None) -> str:
    """One readout as the panel shows it."""
    if r is None:
        return f"**{NO_DEPTH}**"
    lines = [
        f"**pixel** ({r.uv[0]}, {r.uv[1]})" + (f", frame {frame}" if frame is not None else "") + "  ",
        f"**relative depth** {r.rel:.4g}  ",
        f"**metric depth** {r.depth_m:.3f} ± {r.sigma_m:.3f} m  ",
    ]
    if r.gt_m is not None:
        lines.append(f"**GT depth** {r.gt_m:.3f} m, **error** {100 * r.error_m:+.1f} cm  ")
    return "\n".join(lines)


def distance_markdown(dist: Distance | None, picks: int) -> str:
    """The ruler's line (how many picks it still needs when it has no reading)."""
    if dist is None:
        return f"**ruler** pick {2 - picks} more point{'s' if picks == 0 else ''}" if picks < 2 else f"**{NO_DEPTH}**"
    gt = "" if dist.gt_m is None else f" (GT {dist.gt_m:.3f} m, error {100 * (dist.distance_m - dist.gt_m):+.1f} cm)"
    return f"**distance** {dist.distance_m:.3f} ± {dist.sigma_m:.3f} m{gt}"
