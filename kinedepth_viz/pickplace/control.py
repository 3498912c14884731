"""End-effector control to a pixel goal (paper section "End Effector Control").

Data flow of one control step: the goal pixel g^p and the end-effector keypoint γ^x are lifted to 3D
with the *estimated* depth regressor (paper eqs. compute_goal and state), an LQR on the single-
integrator model x_{t+1} = x_t + u_t gives one Cartesian step u_t, and differential inverse kinematics
turns u_t into the next joint configuration. Both 3D points go through the same regressor so that a
bias in β shifts goal and state alike (the paper's reason for not using forward kinematics for x_t).

Positions are expressed in the robot base frame; the LQR is invariant to that choice because its
model (A = B = I) and a diagonal/isotropic Q, R are rotation invariant.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg

from ..core.camera import PinholeCamera
from ..core.regressors.registry import get_regressor
from ..robot.kinematics import perturbed_poses

__all__ = ["DifferentialIK", "LQRController", "goal_from_pixel", "lqr_step", "solve_lqr", "state_from_keypoint"]


# --------------------------------------------------------------------------------------- LQR
def _as_weight(W: npt.ArrayLike, n: int | None, name: str) -> np.ndarray:
    arr = np.asarray(W, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr * np.eye(1 if n is None else n)
    elif arr.ndim == 1:
        arr = np.diag(arr)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or (n is not None and arr.shape[0] != n):
        raise ValueError(f"{name} must be a scalar, a ({n},) diagonal or a ({n}, {n}) matrix, got {np.shape(W)}")
    return arr


def solve_lqr(Q: npt.ArrayLike, R: npt.ArrayLike, *, dim: int = 3) -> np.ndarray:
    """The infinite-horizon LQR gain for x_{t+1} = x_t + u_t (paper's cost J, A = B = I).

    Solves the discrete algebraic Riccati equation P = Q + P - P (R + P)^-1 P with
    ``scipy.linalg.solve_discrete_are`` and returns K = (R + P)^-1 P, so that u = -K (x - g).

    Args:
        Q: state weight: a scalar (times identity), a (dim,) diagonal or a (dim, dim) matrix; PSD.
        R: action weight, same forms; positive definite.
        dim: state dimension used when both Q and R are given as scalars.

    Returns:
        K: (dim, dim) float64 feedback gain.
    """
    n = None
    for W in (Q, R):
        if np.ndim(W) >= 1:
            n = np.shape(W)[0]
    n = dim if n is None else n
    Qm, Rm = _as_weight(Q, n, "Q"), _as_weight(R, n, "R")
    if np.any(np.linalg.eigvalsh((Rm + Rm.T) / 2) <= 0):
        raise ValueError("R must be positive definite")
    eye = np.eye(n)
    P = scipy.linalg.solve_discrete_are(eye, eye, Qm, Rm)
    return np.linalg.solve(Rm + P, P)


def lqr_step(x: npt.ArrayLike, goal: npt.ArrayLike, K: np.ndarray, *, max_step: float | None = None) -> np.ndarray:
    """One LQR action u = -K (x - goal), optionally clamped in Euclidean norm.

    The clamp scales the whole vector (direction kept) so that a far goal gives a straight-line
    approach at ``max_step`` per step instead of one large jump the IK could not follow.

    Args:
        x: (n,) current state (end-effector position, metres).
        goal: (n,) goal position.
        K: (n, n) gain from :func:`solve_lqr`.
        max_step: optional bound on ||u|| (metres per step).

    Returns:
        u: (n,) float64 action, x_{t+1} = x_t + u.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    g = np.asarray(goal, dtype=np.float64).reshape(-1)
    if x.shape != g.shape or K.shape != (x.size, x.size):
        raise ValueError(f"shapes do not match: x {x.shape}, goal {g.shape}, K {K.shape}")
    u = -K @ (x - g)
    if max_step is not None:
        norm = float(np.linalg.norm(u))
        if norm > max_step > 0:
            u *= max_step / norm
    return u


@dataclasses.dataclass(frozen=True)
class LQRController:
    """The paper's receding-horizon LQR: re-solved each step, one action taken."""

    Q: float | tuple[float, ...] = 1.0
    """State weight (scalar = isotropic)."""
    R: float | tuple[float, ...] = 1.0
    """Action weight (scalar = isotropic)."""
    max_step_m: float | None = 0.02
    """Largest Cartesian step per control step in metres (None: unclamped)."""
    dim: int = 3

    @functools.cached_property
    def K(self) -> np.ndarray:
        """(dim, dim) gain; constant for A = B = I, so 're-solving' each step gives the same K: solved once
        per controller (read-only)."""
        K = solve_lqr(self.Q, self.R, dim=self.dim)
        K.setflags(write=False)
        return K

    def action(self, x: npt.ArrayLike, goal: npt.ArrayLike) -> np.ndarray:
        """(dim,) action u_t towards ``goal`` from ``x``."""
        return lqr_step(x, goal, self.K, max_step=self.max_step_m)


# ------------------------------------------------------------------------ pixel -> 3D points
def goal_from_pixel(
    camera: PinholeCamera,
    uv_px: npt.ArrayLike,
    rel_at_px: float | npt.ArrayLike,
    beta: npt.ArrayLike,
    regressor: Any = "poly2",
) -> np.ndarray:
    """Lift a goal pixel to 3D with the depth regressor (paper eq. compute_goal).

    g = f(r(g^p), β) K^-1 g^p in the camera frame, then mapped into the base frame.

    Args:
        camera: the calibrated camera of the frame.
        uv_px: (2,) goal pixel g^p (u, v), or (N, 2) pixels.
        rel_at_px: relative depth r(g^p) at that pixel (scalar, or (N,)).
        beta: regressor parameters β_t.
        regressor: a regressor object with ``apply(rel, beta)`` or a family name for
            ``core.regressors.registry.get_regressor``.

    Returns:
        (3,) base-frame point in metres ((N, 3) for N pixels). NaN where the metric depth is not
        finite or not positive (a goal behind the camera is no goal).
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    single = uv.ndim == 1
    uv = uv.reshape(-1, 2)
    rel = np.asarray(rel_at_px, dtype=np.float64).reshape(-1)
    if rel.shape[0] != uv.shape[0]:
        raise ValueError(f"{uv.shape[0]} pixels but {rel.shape[0]} relative depths")
    depth_m = np.asarray(get_regressor(regressor).apply(rel, np.asarray(beta, dtype=np.float64)), dtype=np.float64)
    depth_m = depth_m.reshape(-1)
    p = camera.backproject(uv, depth_m)
    with np.errstate(invalid="ignore"):
        p[~(np.isfinite(depth_m) & (depth_m > 0))] = np.nan
    return p[0] if single else p


def state_from_keypoint(
    camera: PinholeCamera,
    uv_px: npt.ArrayLike,
    rel_at_px: float | npt.ArrayLike,
    beta: npt.ArrayLike,
    regressor: Any = "poly2",
) -> np.ndarray:
    """End-effector state x_t from its keypoint γ^x (paper eq. state); same lift as the goal."""
    return goal_from_pixel(camera, uv_px, rel_at_px, beta, regressor)


# ----------------------------------------------------------------------- differential IK
class DifferentialIK:
    """Damped-least-squares position IK of one link, with a null-space pull to a home pose.

    The position Jacobian is taken by central finite differences of ``robot.fk`` in one batched
    call (2J+1 configurations). That works for any URDF the RobotModel loads, including mimic
    joints and fixed frames such as ``panda_hand_tcp`` that pytorch-kinematics' ``jacobian`` only
    reaches through a serial chain built for that frame; the float64 FK makes the difference
    quotient accurate to ~1e-8.

    Joints that do not move the link (e.g. the Panda's finger) are excluded and never changed.
    Joint limits are respected by clipping and by freezing joints that sit at a limit and are
    pushed outwards, then re-solving for the rest (a simple active-set loop).
    """

    def __init__(
        self,
        robot: Any,
        link: str = "panda_hand_tcp",
        *,
        q_home: npt.ArrayLike | None = None,
        damping: float = 1e-2,
        nullspace_gain: float = 0.1,
        max_joint_step: float = 0.2,
        fd_eps: float = 1e-6,
        limit_margin: float = 1e-4,
    ) -> None:
        """Args:
        robot: a RobotModel (``fk``, ``joint_limits``, ``actuated_joint_names``).
        link: link whose origin is controlled.
        q_home: (J,) null-space attractor; default: ``robot.home_q``, else the middle of the limits.
        damping: λ of the damped least squares (metres), trades accuracy near singularities.
        nullspace_gain: fraction of (q_home - q) applied per step in the null space.
        max_joint_step: largest |Δq_j| per step (rad or m), keeps steps inside FD validity.
        fd_eps: finite-difference step for the Jacobian.
        limit_margin: distance kept from each joint limit.
        """
        self.robot = robot
        self.link = link
        lower, upper = self._limits(robot)
        self.lower = lower + limit_margin
        self.upper = upper - limit_margin
        if q_home is None:
            home = getattr(robot, "home_q", None)
            q_home = (self.lower + self.upper) / 2 if home is None else home
        self.q_home = np.clip(np.asarray(q_home, dtype=np.float64).copy(), self.lower, self.upper)
        if self.q_home.shape != self.lower.shape:
            raise ValueError(f"q_home must have shape {self.lower.shape}, got {self.q_home.shape}")
        self.damping = float(damping)
        self.nullspace_gain = float(nullspace_gain)
        self.max_joint_step = float(max_joint_step)
        self.fd_eps = float(fd_eps)
        _, J = self.jacobian(self.q_home)
        # A joint moves the link if its column is non-zero anywhere; checked at home and at a
        # perturbed pose so that an accidental zero column at one configuration does not drop it.
        _, J2 = self.jacobian(np.clip(self.q_home + 0.1, self.lower, self.upper))
        self.active = (np.abs(J).max(axis=0) > 1e-9) | (np.abs(J2).max(axis=0) > 1e-9)

    @staticmethod
    def _limits(robot: Any) -> tuple[np.ndarray, np.ndarray]:
        lim = robot.joint_limits
        names = list(robot.actuated_joint_names)
        if isinstance(lim, dict):
            arr = np.array([lim[n] for n in names], dtype=np.float64)
        elif isinstance(lim, tuple) and len(lim) == 2 and np.shape(lim[0]) == (len(names),):
            arr = np.stack([np.asarray(lim[0]), np.asarray(lim[1])], axis=1).astype(np.float64)
        else:
            arr = np.asarray(lim, dtype=np.float64)
        if arr.shape != (len(names), 2):
            raise ValueError(f"joint limits must give (lower, upper) for {len(names)} joints, got {arr.shape}")
        return arr[:, 0].copy(), arr[:, 1].copy()

    # ------------------------------------------------------------------ kinematics
    def position(self, q: npt.ArrayLike) -> np.ndarray:
        """(3,) base-frame position of the link origin at q."""
        return np.asarray(self.robot.fk(np.asarray(q, dtype=np.float64))[self.link], dtype=np.float64)[:3, 3]

    def jacobian(self, q: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Position and (3, J) position Jacobian of the link at q (central differences)."""
        q = np.asarray(q, dtype=np.float64)
        T0, T_plus, T_minus = perturbed_poses(self.robot, q, self.link, range(q.shape[0]), self.fd_eps)
        return T0[:3, 3], (T_plus[:, :3, 3] - T_minus[:, :3, 3]).T / (2 * self.fd_eps)

    # ------------------------------------------------------------------ control
    def step(self, q: npt.ArrayLike, dx_base: npt.ArrayLike) -> np.ndarray:
        """One IK step: the joint configuration that moves the link by ``dx_base`` (first order).

        Args:
            q: (J,) current joint angles (actuated order).
            dx_base: (3,) desired change of the link position in the base frame, metres.

        Returns:
            (J,) new joint angles, inside the joint limits; inactive joints unchanged.
        """
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        dx = np.asarray(dx_base, dtype=np.float64).reshape(-1)
        if q.shape != self.lower.shape or dx.shape != (3,):
            raise ValueError(f"q must be {self.lower.shape} and dx_base (3,), got {q.shape}, {dx.shape}")
        _, J = self.jacobian(q)
        free = self.active.copy()
        dq = np.zeros_like(q)
        for _ in range(q.size):
            dq = np.zeros_like(q)
            Jf = J[:, free]
            # Damped least squares: J^T (J J^T + λ² I)^-1 dx (Nakamura & Hanafusa / Wampler).
            JJt = Jf @ Jf.T + self.damping**2 * np.eye(3)
            dq_f = Jf.T @ np.linalg.solve(JJt, dx)
            # Null-space term (I - J⁺J) k (q_home - q) keeps the elbow away from limits.
            J_pinv = Jf.T @ np.linalg.inv(JJt)
            N = np.eye(Jf.shape[1]) - J_pinv @ Jf
            dq_f += N @ (self.nullspace_gain * (self.q_home[free] - q[free]))
            dq[free] = dq_f
            biggest = np.abs(dq).max()
            if biggest > self.max_joint_step:
                dq *= self.max_joint_step / biggest
            q_new = q + dq
            blocked = free & (((q_new < self.lower) & (dq < 0)) | ((q_new > self.upper) & (dq > 0)))
            if not blocked.any():
                break
            free &= ~blocked
            if not free.any():
                dq = np.zeros_like(q)
                break
        return np.clip(q + dq, np.minimum(self.lower, q), np.maximum(self.upper, q))

    def solve(
        self,
        q0: npt.ArrayLike,
        target_base: npt.ArrayLike,
        *,
        max_iters: int = 200,
        tol_m: float = 1e-4,
        max_step_m: float = 0.05,
    ) -> tuple[np.ndarray, float]:
        """Iterate :meth:`step` until the link reaches ``target_base``.

        Returns:
            (q, error_m): final joint angles and remaining position error in metres.
        """
        q = np.asarray(q0, dtype=np.float64).copy()
        target = np.asarray(target_base, dtype=np.float64).reshape(3)
        err = float("inf")
        for _ in range(max_iters):
            e = target - self.position(q)
            err = float(np.linalg.norm(e))
            if err < tol_m:
                break
            if err > max_step_m:
                e *= max_step_m / err
            q = self.step(q, e)
        else:
            err = float(np.linalg.norm(target - self.position(q)))
        return q, err
