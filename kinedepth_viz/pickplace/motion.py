"""Hand-orientation helpers of the pick-and-place controller (``pickplace_episode``): the joint-7 angle
that turns the downward-pointing hand onto the marker's yaw, the hand-down target orientation, and the
orientation correction in the null space of the TCP's position Jacobian that holds it during the
Cartesian (LQR + differential IK) motion.
"""

from __future__ import annotations

import math

import numpy as np

from ..robot.kinematics import perturbed_poses, rotation_error
from ..robot.model import RobotModel


def hold_orientation(
    robot: RobotModel, q: np.ndarray, R_des: np.ndarray, link: str, arm: np.ndarray, gain: float = 0.7
) -> np.ndarray:
    """One orientation correction in the null space of the link's position Jacobian."""
    eps = 1e-6
    T0, T_plus, T_minus = perturbed_poses(robot, q, link, arm, eps)
    e0 = rotation_error(T0[:3, :3], R_des)
    Jp = ((T_plus[:, :3, 3] - T_minus[:, :3, 3]) / (2 * eps)).T
    Jr = -((rotation_error(T_plus[:, :3, :3], R_des) - rotation_error(T_minus[:, :3, :3], R_des)) / (2 * eps)).T
    N = np.eye(len(arm)) - np.linalg.pinv(Jp, rcond=1e-4) @ Jp
    JrN = Jr @ N
    dq = N @ (JrN.T @ np.linalg.solve(JrN @ JrN.T + 1e-4 * np.eye(3), gain * e0))
    out = q.copy()
    out[arm] = np.clip(q[arm] + np.clip(dq, -0.2, 0.2), robot.joint_limits[arm, 0], robot.joint_limits[arm, 1])
    return out


def joint7_for_yaw(robot: RobotModel, q: np.ndarray, yaw: float) -> float:
    """Joint-7 angle that lays the hand's x axis along a horizontal axis of angle ``yaw`` (sign-free).

    The hand points down, so joint 7 turns the TCP's x axis about the vertical; the rate dyaw/dq7 is a
    finite difference (0.1 rad), the turn the smaller one (mod π), clipped to the joint limits.
    """
    T0 = robot.fk(q)["panda_hand_tcp"]
    q_test = q.copy()
    q_test[6] += 0.1
    dyaw = math.atan2(*robot.fk(q_test)["panda_hand_tcp"][1::-1, 0]) - math.atan2(*T0[1::-1, 0])
    dyaw_dq = ((dyaw + math.pi) % (2 * math.pi) - math.pi) / 0.1
    d = (yaw - math.atan2(T0[1, 0], T0[0, 0]) + math.pi / 2) % math.pi - math.pi / 2
    return float(np.clip(q[6] + d / dyaw_dq, *robot.joint_limits[6]))


def hand_down_orientation(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """The TCP orientation to hold: z straight down, x the current x axis projected onto the horizontal."""
    R_now = robot.fk(q)["panda_hand_tcp"][:3, :3]
    z = np.array([0.0, 0.0, -1.0])
    x = R_now[:, 0] - (R_now[:, 0] @ z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)
