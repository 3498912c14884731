"""Pinhole camera: the geometry between the robot base frame and the image.

OpenCV conventions: camera x right, y down, z forward; pixel (0, 0) is the centre of the top-left
pixel; depth is the camera-frame z (not the ray length). ``T_cam_base`` maps base-frame points
into the camera frame: ``p_cam = R p_base + t``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from .limits import check_image_size


def _as_points(p: npt.ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(p, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    return arr


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """A calibrated pinhole camera with its pose relative to the robot base."""

    K: np.ndarray
    """(3, 3) float64 intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels."""
    width: int
    """Image width W in pixels."""
    height: int
    """Image height H in pixels."""
    T_cam_base: np.ndarray
    """(4, 4) float64 rigid transform mapping base-frame coordinates into the camera frame."""

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        T = np.asarray(self.T_cam_base, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must have shape (3, 3), got {K.shape}")
        if T.shape != (4, 4):
            raise ValueError(f"T_cam_base must have shape (4, 4), got {T.shape}")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(T))):
            raise ValueError("K and T_cam_base must be finite")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("T_cam_base rotation is not a proper rotation matrix")
        check_image_size(int(self.width), int(self.height), "camera")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "T_cam_base", T)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ----------------------------------------------------------------- constructors
    @staticmethod
    def look_at(
        eye_base: npt.ArrayLike,
        target_base: npt.ArrayLike,
        *,
        width: int,
        height: int,
        fx: float,
        fy: float | None = None,
        cx: float | None = None,
        cy: float | None = None,
        up_base: npt.ArrayLike = (0.0, 0.0, 1.0),
    ) -> PinholeCamera:
        """A camera at ``eye_base`` looking at ``target_base``, image "up" towards ``up_base``."""
        eye = np.asarray(eye_base, dtype=np.float64)
        z = np.asarray(target_base, dtype=np.float64) - eye
        z /= np.linalg.norm(z)
        up = np.asarray(up_base, dtype=np.float64)
        x = np.cross(z, up)  # image right
        if np.linalg.norm(x) < 1e-9:
            raise ValueError("viewing direction is parallel to the up vector")
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # image down
        R_base_cam = np.stack([x, y, z], axis=1)
        T_base_cam = np.eye(4)
        T_base_cam[:3, :3] = R_base_cam
        T_base_cam[:3, 3] = eye
        K = np.array(
            [
                [fx, 0.0, (width - 1) / 2 if cx is None else cx],
                [0.0, fx if fy is None else fy, (height - 1) / 2 if cy is None else cy],
                [0.0, 0.0, 1.0],
            ]
        )
        return PinholeCamera(K=K, width=width, height=height, T_cam_base=np.linalg.inv(T_base_cam))

    # ----------------------------------------------------------------- properties
    @property
    def T_base_cam(self) -> np.ndarray:
        """(4, 4) inverse of ``T_cam_base``: camera frame -> base frame."""
        R = self.T_cam_base[:3, :3]
        t = self.T_cam_base[:3, 3]
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ t
        return T

    @property
    def position_base(self) -> np.ndarray:
        """(3,) optical centre in the base frame, metres."""
        return self.T_base_cam[:3, 3]

    def scaled(self, factor: float) -> PinholeCamera:
        """The same camera with the image resized by ``factor`` (pixel-centre convention kept)."""
        w, h = round(self.width * factor), round(self.height * factor)
        sx, sy = w / self.width, h / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return PinholeCamera(K=K, width=w, height=h, T_cam_base=self.T_cam_base)

    # ----------------------------------------------------------------- geometry
    def to_camera(self, p_base: npt.ArrayLike) -> np.ndarray:
        """(N, 3) base-frame points -> (N, 3) camera-frame points."""
        p = _as_points(p_base, "p_base")
        return p @ self.T_cam_base[:3, :3].T + self.T_cam_base[:3, 3]

    def project(self, p_base: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Project base-frame points.

        Returns:
            uv_px: (N, 2) pixel coordinates (u right, v down). NaN where depth <= 0.
            depth_m: (N,) camera-frame z in metres (may be <= 0 for points behind the camera).
        """
        p_cam = self.to_camera(p_base)
        z = p_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.K[0, 0] * p_cam[:, 0] / z + self.K[0, 1] * p_cam[:, 1] / z + self.K[0, 2]
            v = self.K[1, 1] * p_cam[:, 1] / z + self.K[1, 2]
        uv = np.stack([u, v], axis=1)
        uv[z <= 0] = np.nan
        return uv, z

    def in_image(self, uv_px: npt.ArrayLike, margin_px: float = 0.0) -> np.ndarray:
        """(N,) bool: pixel lies inside the image (pixel centres span [-0.5, W-0.5))."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        with np.errstate(invalid="ignore"):
            return (
                np.isfinite(uv).all(axis=1)
                & (uv[:, 0] >= -0.5 + margin_px)
                & (uv[:, 0] < self.width - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px)
                & (uv[:, 1] < self.height - 0.5 - margin_px)
            )

    def rays_cam(self, uv_px: npt.ArrayLike) -> np.ndarray:
        """(N, 2) pixels -> (N, 3) camera-frame ray directions with z = 1 (K^-1 [u, v, 1])."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        hom = np.concatenate([uv, np.ones((len(uv), 1))], axis=1)
        return hom @ np.linalg.inv(self.K).T

    def backproject(self, uv_px: npt.ArrayLike, depth_m: npt.ArrayLike) -> np.ndarray:
        """Pixels with camera-frame depth -> (N, 3) base-frame points (paper eq. compute_goal)."""
        d = np.asarray(depth_m, dtype=np.float64).reshape(-1)
        p_cam = self.rays_cam(uv_px) * d[:, None]
        T = self.T_base_cam
        return p_cam @ T[:3, :3].T + T[:3, 3]

    def pixel_grid(self, stride: int = 1) -> np.ndarray:
        """(H', W', 2) pixel coordinates (u, v) of every ``stride``-th pixel."""
        v, u = np.mgrid[0 : self.height : stride, 0 : self.width : stride]
        return np.stack([u, v], axis=-1).astype(np.float64)

    def depth_to_points(
        self, depth_m: np.ndarray, *, mask: np.ndarray | None = None, stride: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """A depth map -> a point cloud in the base frame.

        Args:
            depth_m: (H, W) camera-frame depth in metres; non-finite or <= 0 pixels are dropped.
            mask: optional (H, W) bool, pixels to keep.
            stride: keep every ``stride``-th pixel in u and v.

        Returns:
            p_base: (N, 3) float64 points in the base frame.
            index: (N, 2) int (row, col) of each point in the full-resolution image.
        """
        depth_m = np.asarray(depth_m)
        if depth_m.shape != (self.height, self.width):
            raise ValueError(f"depth map shape {depth_m.shape} != camera size {(self.height, self.width)}")
        d = depth_m[::stride, ::stride]
        keep = np.isfinite(d) & (d > 0)
        if mask is not None:
            keep &= np.asarray(mask, dtype=bool)[::stride, ::stride]
        rows, cols = np.nonzero(keep)
        rows_full, cols_full = rows * stride, cols * stride
        uv = np.stack([cols_full, rows_full], axis=1).astype(np.float64)
        p_base = self.backproject(uv, d[rows, cols])
        return p_base, np.stack([rows_full, cols_full], axis=1)
