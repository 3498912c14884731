"""Reading the relative depth map r at a keypoint: where, and how, r(γ^i) is sampled.

Used by ``observe.keypoints.KeypointProjector`` (and the pixel refinement in ``tracking``). Two rules,
``REL_SAMPLING``:

- ``"interior_nearest"`` (default): the keypoint's measurement is taken at the nearest pixel
  *centre* within ``radius_px`` of γ^i that shows the keypoint's own surface well inside the
  robot's silhouette (:class:`InteriorPixelFinder`), and r is that pixel's value (no
  interpolation, :func:`sample_pixel`). o^i is then the robot surface depth along that pixel's
  ray, so r and o^i describe the same surface point.
- ``"bilinear"``: r is interpolated at the sub-pixel γ^i itself (:func:`sample_bilinear`). At the
  arm's outline this mixes the robot's r with the background's across a depth step, so even a
  perfect depth model (r = 1/Z) gives errors of tens of centimetres there
  (``benchmarks/kpsample.py`` measures them). Kept so that numbers scored that way can be
  reproduced.

A depth model smooths silhouettes, so the chosen pixel must not lie on the edge: every pixel of
its (2e+1)² window (``erode_px`` = e) must show the robot too, within ``edge_depth_m`` of each
other (no depth step between two parts of the arm inside the window either).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np
import numpy.typing as npt

__all__ = ["REL_SAMPLING", "InteriorPixelFinder", "InteriorPixels", "RelSampling", "sample_bilinear", "sample_pixel"]

RelSampling = Literal["interior_nearest", "bilinear"]
REL_SAMPLING: tuple[str, ...] = ("interior_nearest", "bilinear")
"""The sampling rules of r at a keypoint (module doc); the first is the default."""


def sample_bilinear(img: npt.ArrayLike, uv: npt.ArrayLike) -> np.ndarray:
    """Bilinear samples of an (H, W) image at (N, 2) pixel positions (u, v).

    Pixel (0, 0) is the centre of the top-left pixel. Positions inside the image
    ([-0.5, W-0.5) x [-0.5, H-0.5)) but beyond the outermost pixel centres use the edge pixels;
    positions outside the image, or non-finite, give NaN.

    Returns:
        (N,) float64.
    """
    im = np.asarray(img)
    if im.ndim != 2:
        raise ValueError(f"img must have shape (H, W), got {im.shape}")
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w = im.shape
    out = np.full(len(pts), np.nan)
    with np.errstate(invalid="ignore"):
        inside = (
            np.isfinite(pts).all(axis=1)
            & (pts[:, 0] >= -0.5)
            & (pts[:, 0] < w - 0.5)
            & (pts[:, 1] >= -0.5)
            & (pts[:, 1] < h - 0.5)
        )
    if not inside.any():
        return out
    u = np.clip(pts[inside, 0], 0.0, w - 1.0)
    v = np.clip(pts[inside, 1], 0.0, h - 1.0)
    u0 = np.minimum(np.floor(u).astype(np.int64), max(w - 2, 0))
    v0 = np.minimum(np.floor(v).astype(np.int64), max(h - 2, 0))
    u1 = np.minimum(u0 + 1, w - 1)
    v1 = np.minimum(v0 + 1, h - 1)
    fu, fv = u - u0, v - v0
    f = im.astype(np.float64, copy=False)
    out[inside] = (
        f[v0, u0] * (1 - fu) * (1 - fv) + f[v0, u1] * fu * (1 - fv) + f[v1, u0] * (1 - fu) * fv + f[v1, u1] * fu * fv
    )
    return out


def sample_pixel(img: npt.ArrayLike, uv: npt.ArrayLike) -> np.ndarray:
    """Values of an (H, W) image at the pixel whose centre is nearest to each (N, 2) position (u, v).

    No interpolation: the pixel is ``floor(u + 0.5), floor(v + 0.5)`` (pixel (0, 0) is the centre of
    the top-left pixel). Positions outside the image, or non-finite, give NaN.

    Returns:
        (N,) float64.
    """
    im = np.asarray(img)
    if im.ndim != 2:
        raise ValueError(f"img must have shape (H, W), got {im.shape}")
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(pts), np.nan)
    with np.errstate(invalid="ignore"):
        col = np.floor(pts[:, 0] + 0.5)
        row = np.floor(pts[:, 1] + 0.5)
        ok = np.isfinite(pts).all(axis=1) & (col >= 0) & (col < im.shape[1]) & (row >= 0) & (row < im.shape[0])
    out[ok] = im[row[ok].astype(np.int64), col[ok].astype(np.int64)]
    return out


@dataclasses.dataclass(frozen=True)
class InteriorPixels:
    """The pixel chosen for each of M keypoints by :meth:`InteriorPixelFinder.find`."""

    uv_px: np.ndarray
    """(M, 2) float64 pixel centre (integer u, v) chosen for each keypoint; NaN where none was found."""
    depth_m: np.ndarray
    """(M,) float64 camera z of the robot surface along that pixel's ray, metres; NaN where none."""
    found: np.ndarray
    """(M,) bool: a pixel was found (all of the rule in :class:`InteriorPixelFinder` holds)."""


class InteriorPixelFinder:
    """For each keypoint, the nearest pixel centre near γ^i that shows its own surface, inside the silhouette.

    A pixel centre p qualifies for keypoint i when

    1. |p - γ^i| <= ``radius_px`` and every pixel of p's (2e+1)² window lies in the image;
    2. the ray through p hits a part of ``A_i`` (the keypoint's allowed parts) first, at camera
       z d_p with |z_i - d_p| <= tol_i (``KeypointProjector``'s visibility rules 2 and 3, at p);
    3. every ray of the window hits the robot, and the window's depths span <= ``edge_depth_m``.

    Of the qualifying pixels the one nearest to γ^i is taken (ties: the first in row-major order
    of the offsets). The caller casts the rays of :meth:`box_pixels` (candidates and their windows;
    81 per keypoint with the defaults, radius 3 px and e = 1) for all keypoints in one batched
    ``MeshScene.cast_parts`` call and hands the hits to :meth:`find`.
    ``radius_px`` is in pixels of the image, so it covers a smaller part of the arm at a higher
    resolution.
    """

    def __init__(self, *, radius_px: float = 3.0, erode_px: int = 1, edge_depth_m: float = 0.03) -> None:
        """
        Args:
            radius_px: search radius around γ^i, pixels (>= 1, so the pixel containing γ^i is a candidate).
            erode_px: half-width e of the window that must show the robot too (0: the pixel only).
            edge_depth_m: largest depth span inside the window, metres (> 0).
        """
        if not radius_px >= 1.0 or not math.isfinite(radius_px):
            raise ValueError(f"radius_px must be a finite number >= 1, got {radius_px}")
        if int(erode_px) != erode_px or erode_px < 0:
            raise ValueError(f"erode_px must be an integer >= 0, got {erode_px}")
        if not edge_depth_m > 0:
            raise ValueError(f"edge_depth_m must be > 0, got {edge_depth_m}")
        self.radius_px = float(radius_px)
        self.erode_px = int(erode_px)
        self.edge_depth_m = float(edge_depth_m)
        # |p - γ| <= radius and |γ - round(γ)| <= 0.5 per axis: |p - round(γ)| <= floor(radius + 0.5) per axis
        r, e = int(math.floor(self.radius_px + 0.5)), self.erode_px
        k = r + e  # half-width of the box of rays cast around the pixel nearest to γ^i
        dv, du = np.mgrid[-k : k + 1, -k : k + 1]
        self._offsets = np.stack([du.ravel(), dv.ravel()], axis=1).astype(np.float64)  # (B, 2)
        side = 2 * k + 1
        cand = np.flatnonzero((np.abs(du.ravel()) <= r) & (np.abs(dv.ravel()) <= r))
        wv, wu = np.mgrid[-e : e + 1, -e : e + 1]
        win = (dv.ravel()[cand, None] + wv.ravel()[None] + k) * side + (du.ravel()[cand, None] + wu.ravel()[None] + k)
        self._cand = cand  # (C,) indices into the box of the candidate centres
        self._window = win  # (C, (2e+1)²) indices into the box of each candidate's window

    @property
    def rays_per_keypoint(self) -> int:
        """Number of rays cast per searched keypoint."""
        return len(self._offsets)

    def box_pixels(self, uv: np.ndarray) -> np.ndarray:
        """(N, B, 2) the pixel centres to cast around each (N, 2) γ: the (2(r+e)+1)² box centred on
        the pixel nearest to γ, r = floor(radius_px + 0.5) (NaN rows stay NaN)."""
        centre = np.floor(np.asarray(uv, dtype=np.float64) + 0.5)
        return centre[:, None, :] + self._offsets[None]

    def find(
        self,
        box_depth_m: np.ndarray,
        box_part: np.ndarray,
        uv: np.ndarray,
        z: np.ndarray,
        allowed: np.ndarray,
        tol_m: np.ndarray,
    ) -> InteriorPixels:
        """Choose the pixel of each keypoint from the casts of its box (see :meth:`box_pixels`).

        Args:
            box_depth_m: (N, B) camera z of each box ray's first hit (inf: no hit or outside the image).
            box_part: (N, B) scene part index of each box ray's first hit (-1: none).
            uv: (N, 2) γ^i.
            z: (N,) camera z of each keypoint.
            allowed: (N, P) bool, the parts of ``A_i`` among the scene's P parts.
            tol_m: (N,) allowed |z_i - d_p| (rho_i + occlusion tolerance).
        """
        n = len(uv)
        pix = self.box_pixels(uv)[:, self._cand]  # (N, C, 2)
        d = box_depth_m[:, self._cand]
        part = box_part[:, self._cand]
        rows = np.arange(n)[:, None]
        own = np.isfinite(d) & (part >= 0) & allowed[rows, np.maximum(part, 0)]
        win = box_depth_m[:, self._window]  # (N, C, w)
        with np.errstate(invalid="ignore"):
            hi, lo = win.max(axis=2), win.min(axis=2)
            flat = np.isfinite(hi) & (hi - lo <= self.edge_depth_m)
            near = np.abs(z[:, None] - d) <= tol_m[:, None]
            dist = np.linalg.norm(pix - uv[:, None, :], axis=2)
            ok = own & near & flat & (dist <= self.radius_px)
        score = np.where(ok, dist, np.inf)
        j = np.argmin(score, axis=1)
        i = np.arange(n)
        found = np.isfinite(score[i, j])
        uv_out = np.where(found[:, None], pix[i, j], np.nan)
        depth = np.where(found, d[i, j], np.nan)
        return InteriorPixels(uv_px=uv_out, depth_m=depth, found=found)
