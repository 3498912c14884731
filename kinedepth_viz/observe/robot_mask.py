"""The robot's image silhouette from kinematics alone, conservatively dilated: what may move in the image.

``RobotMask`` projects, for each link, the vertices of the convex hull of its mesh (posed by FK) with
the calibrated camera and fills their 2-D convex hull, dilated by ``margin_frac`` of the image's
short side (the depth model smears the arm's outline over a few pixels, docs/simulator.md). The
convex hull of a projected convex hull contains the link's silhouette, so no robot pixel is missed
where the model and the calibration are right; a link partly behind the camera marks the whole
image (nothing reliable can be said). Used by the static-scene anchoring (``core.anchoring``) to
keep the arm out of the static pixels; no ray cast, about a millisecond per frame.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from ..core.camera import PinholeCamera
from ..robot.model import RobotModel

__all__ = ["RobotMask"]


class RobotMask:
    """Dilated robot silhouette from FK (module doc)."""

    def __init__(self, robot: RobotModel, *, margin_frac: float = 0.02) -> None:
        if not (np.isfinite(margin_frac) and 0 <= margin_frac < 0.5):
            raise ValueError(f"robot mask: margin_frac must be in [0, 0.5), got {margin_frac!r}")
        self.robot = robot
        self.margin_frac = float(margin_frac)
        self._hulls = {
            link: np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
            for link, mesh in robot.link_meshes("collision").items()
        }

    def __call__(self, q: npt.ArrayLike, camera: PinholeCamera, *, stride: int = 1) -> np.ndarray:
        """Bool mask, True where the robot may be seen at joint values ``q``.

        ``stride`` > 1: the mask at the pixel centres ``stride // 2 + k * stride`` only (the anchoring
        grid, ``core.anchoring.StaticAnchor.grid``), drawn at that resolution (cheaper than subsampling).
        """
        T = self.robot.fk(q)
        h, w = camera.height, camera.width
        off = stride // 2
        gh, gw = len(range(off, h, stride)), len(range(off, w, stride))
        mask = np.zeros((gh, gw), dtype=np.uint8)
        margin = max(1, int(round(self.margin_frac * min(h, w) / stride)))
        for link, verts in self._hulls.items():
            Tl = T[link]
            uv, z = camera.project(verts @ Tl[:3, :3].T + Tl[:3, 3])
            if np.any(z <= 1e-3):
                if np.any(z > 1e-3):
                    mask[:] = 1  # a link straddling the camera plane: its projection is unbounded
                    break
                continue  # wholly behind the camera
            # pixel centres are at integer (u, v) (PinholeCamera), as in cv2; 2 fractional bits
            pts = np.round((uv - off) / stride * 4).astype(np.int32)
            hull = cv2.convexHull(pts)
            cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=2)
            cv2.polylines(mask, [hull], True, 1, thickness=2 * margin + 1, lineType=cv2.LINE_8, shift=2)
        return mask.astype(bool)
