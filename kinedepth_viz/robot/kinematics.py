"""Kinematics helpers shared by the trajectory generator, the pick-place controller and the IK:
the one finite-difference Jacobian (central differences of ``RobotModel.fk`` in one batched call)
and the one rotation error."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .model import RobotModel


def rotation_error(R: np.ndarray, R_des: np.ndarray) -> np.ndarray:
    """½ Σ_i r_i × r*_i over the rotation columns: (..., 3), zero only at R = R_des (errors below π).

    Args:
        R: (..., 3, 3) current rotations.
        R_des: (3, 3) desired rotation.
    """
    return 0.5 * np.cross(np.swapaxes(R, -1, -2), R_des.T).sum(axis=-2)


def perturbed_poses(
    robot: RobotModel, q: np.ndarray, link: str, joints: Sequence[int], eps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``T_base_link`` at q and at q ± eps along each joint of ``joints``, in one batched FK call.

    A central-difference Jacobian of any function f of the pose is then
    ``(f(T_plus) - f(T_minus)).T / (2 eps)``, one column per joint of ``joints``.

    Returns:
        T (4, 4) at q, T_plus (n, 4, 4), T_minus (n, 4, 4) for the n joints.
    """
    batch = np.repeat(np.asarray(q, dtype=np.float64)[None], 1 + 2 * len(joints), axis=0)
    for k, j in enumerate(joints):
        batch[1 + 2 * k, j] += eps
        batch[2 + 2 * k, j] -= eps
    T = np.asarray(robot.fk(batch)[link], dtype=np.float64)
    return T[0], T[1::2], T[2::2]
