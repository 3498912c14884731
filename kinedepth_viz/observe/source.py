"""The protocol every observation source follows, and the one input check they share.

A source turns one frame's joint angles, camera and relative depth map into the samples that update β:
``observe(q, camera, depth_rel) -> Observation`` (pixels γ^i, their kinematic metric depth o^i, the
relative depth r(γ^i) and a visibility mask; paper eq. observation). Sources may take keyword-only
extras (the tracker needs the RGB image; the plane sampler an optional per-frame generator).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from ..core.camera import PinholeCamera
from ..core.types import Observation
from ..robot.model import RobotModel


@runtime_checkable
class ObservationSource(Protocol):
    """Anything that observes the robot's metric depth in one frame."""

    def observe(self, q: npt.ArrayLike, camera: PinholeCamera, depth_rel: np.ndarray | None = None) -> Observation:
        """One frame's observation; ``depth_rel`` (H, W) of the camera's size, or None (rel = NaN)."""
        ...


def check_frame_inputs(
    robot: RobotModel, q: npt.ArrayLike, camera: PinholeCamera, depth_rel: np.ndarray | None
) -> np.ndarray:
    """Validate one frame's inputs to ``observe``: q is one finite configuration of the robot and
    ``depth_rel`` (if given) has the camera's size. Returns q as (J,) float64. Raises ValueError."""
    q = robot.check_q(q)
    if q.ndim != 1:
        raise ValueError(f"observe takes one configuration of shape ({robot.num_joints},), got {q.shape}")
    if depth_rel is not None and np.shape(depth_rel) != (camera.height, camera.width):
        raise ValueError(f"depth_rel shape {np.shape(depth_rel)} != camera size {(camera.height, camera.width)}")
    return q
