"""Tests of kinedepth_viz.pickplace.control: LQR against the closed-form Riccati solution, differential IK
against forward kinematics, and the paper's closed loop to a pixel goal with oracle depth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.regressors.registry import get_regressor
from kinedepth_viz.pickplace.control import (
    DifferentialIK,
    LQRController,
    goal_from_pixel,
    lqr_step,
    solve_lqr,
    state_from_keypoint,
)


def _closed_form_gain(q: float, r: float) -> float:
    """Scalar DARE for A = B = 1: P^2 - qP - qr = 0, K = P / (r + P)."""
    p = (q + np.sqrt(q * q + 4 * q * r)) / 2
    return p / (r + p)


# ----------------------------------------------------------------------------- LQR
@pytest.mark.parametrize(("q", "r"), [(1.0, 1.0), (1.0, 0.01), (0.1, 10.0), (5.0, 0.3)])
def test_lqr_gain_scalar_matches_closed_form(q: float, r: float) -> None:
    K = solve_lqr(q, r, dim=1)
    assert K.shape == (1, 1)
    assert K[0, 0] == pytest.approx(_closed_form_gain(q, r), rel=1e-10)


def test_lqr_gain_diagonal_matches_closed_form_per_axis() -> None:
    Q, R = np.array([1.0, 2.0, 0.5]), np.array([0.1, 1.0, 3.0])
    K = solve_lqr(Q, R)
    expected = np.diag([_closed_form_gain(q, r) for q, r in zip(Q, R)])
    np.testing.assert_allclose(K, expected, rtol=1e-10, atol=1e-12)
    # The matrix form gives the same gain.
    np.testing.assert_allclose(solve_lqr(np.diag(Q), np.diag(R)), expected, rtol=1e-10, atol=1e-12)


def test_lqr_gain_satisfies_riccati_for_full_matrices() -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    Q = A @ A.T + 0.1 * np.eye(3)
    B = rng.normal(size=(3, 3))
    R = B @ B.T + 0.1 * np.eye(3)
    K = solve_lqr(Q, R)
    # Recover P from K = (R + P)^-1 P  =>  P = R K (I - K)^-1, then check the DARE residual.
    P = R @ K @ np.linalg.inv(np.eye(3) - K)
    residual = Q - P @ np.linalg.solve(R + P, P)
    np.testing.assert_allclose(residual, 0.0, atol=1e-9)


def test_lqr_rejects_non_positive_R() -> None:
    with pytest.raises(ValueError, match="positive definite"):
        solve_lqr(1.0, 0.0)


def test_lqr_step_converges_geometrically() -> None:
    K = solve_lqr(1.0, 1.0)
    k = _closed_form_gain(1.0, 1.0)
    x = np.array([0.5, -0.2, 0.3])
    goal = np.array([0.1, 0.1, 0.1])
    e0 = np.linalg.norm(x - goal)
    for t in range(1, 31):
        x = x + lqr_step(x, goal, K)
        # x_{t} - g = (1 - k)^t (x_0 - g) exactly for isotropic weights.
        assert np.linalg.norm(x - goal) == pytest.approx(e0 * (1 - k) ** t, rel=1e-9)
    assert np.linalg.norm(x - goal) < 1e-6


def test_lqr_step_clamp_keeps_direction_and_bounds_norm() -> None:
    K = solve_lqr(1.0, 0.01)
    x, goal = np.zeros(3), np.array([1.0, 2.0, 2.0])
    u = lqr_step(x, goal, K, max_step=0.05)
    assert np.linalg.norm(u) == pytest.approx(0.05)
    np.testing.assert_allclose(u / np.linalg.norm(u), goal / 3.0, atol=1e-12)
    # A small error is not clamped.
    u_small = lqr_step(goal - 1e-3, goal, K, max_step=0.05)
    np.testing.assert_allclose(u_small, K @ np.full(3, 1e-3))
    ctrl = LQRController(Q=1.0, R=0.01, max_step_m=0.05)
    np.testing.assert_allclose(ctrl.action(x, goal), u)


# ----------------------------------------------------------------------------- pixel -> 3D
def _camera() -> PinholeCamera:
    return PinholeCamera.look_at((1.3, 0.0, 0.8), (0.4, 0.0, 0.2), width=320, height=240, fx=300)


def test_goal_from_pixel_inverts_projection_with_exact_regressor() -> None:
    cam = _camera()
    p = np.array([[0.5, 0.2, 0.1], [0.3, -0.1, 0.4], [0.6, 0.0, 0.0]])
    uv, z = cam.project(p)
    # poly2 with β = [0, 1, 0] is the identity: give it the true depth as "relative" depth.
    np.testing.assert_allclose(goal_from_pixel(cam, uv, z, [0.0, 1.0, 0.0], "poly2"), p, atol=1e-12)
    # Disparity input with the inverse-affine family, β = [a, b]: r = (1/z - b) / a.
    a, b = 2.0, 0.1
    r = (1.0 / z - b) / a
    np.testing.assert_allclose(goal_from_pixel(cam, uv, r, [a, b], get_regressor("inverse_affine")), p, atol=1e-12)
    single = state_from_keypoint(cam, uv[0], z[0], [0.0, 1.0, 0.0])
    assert single.shape == (3,)
    np.testing.assert_allclose(single, p[0], atol=1e-12)


def test_goal_from_pixel_nan_for_non_positive_depth() -> None:
    cam = _camera()
    g = goal_from_pixel(cam, [160.0, 120.0], 1.0, [0.0, -1.0, 0.0])
    assert np.isnan(g).all()


# ----------------------------------------------------------------------------- differential IK
@pytest.fixture(scope="module")
def ik(panda) -> DifferentialIK:
    return DifferentialIK(panda, "panda_hand_tcp")


def test_jacobian_matches_pytorch_kinematics(panda, ik) -> None:
    import pytorch_kinematics as pk
    import torch

    # An independent Jacobian: pytorch-kinematics' analytic one on the serial chain to panda_hand
    # (a movable-joint frame it can end at), compared with ours for the same link.
    serial = pk.build_serial_chain_from_urdf(panda.urdf_path.read_bytes(), "panda_hand").to(dtype=torch.float64)
    ik_hand = DifferentialIK(panda, "panda_hand")
    q = panda.home_q + np.array([0.2, -0.1, 0.3, 0.2, -0.4, 0.1, 0.5, 0.0])
    _, J = ik_hand.jacobian(q)
    J_pk = serial.jacobian(torch.from_numpy(q[:7])[None]).numpy()[0, :3]
    np.testing.assert_allclose(J[:, :7], J_pk, atol=1e-6)
    assert np.all(J[:, 7] == 0)  # the finger does not move the hand


def test_ik_reaches_reachable_targets_within_limits(panda, ik) -> None:
    rng = np.random.default_rng(1)
    lim = panda.joint_limits
    for _ in range(8):
        # Reachable by construction: the TCP of a random configuration.
        q_goal = panda.random_configuration(rng, margin=0.1)
        target = ik.position(q_goal)
        q, err = ik.solve(panda.home_q, target, max_iters=300, tol_m=1e-4)
        assert err < 1e-3, f"target {target}: error {err}"
        assert np.linalg.norm(ik.position(q) - target) < 1e-3
        assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])
        assert q[7] == panda.home_q[7]  # inactive finger untouched


def test_ik_step_respects_limits_when_pushed_outward(panda, ik) -> None:
    lim = panda.joint_limits
    q = panda.home_q.copy()
    for _ in range(200):  # push far beyond the workspace: joints must saturate, never exceed
        q = ik.step(q, np.array([0.05, 0.0, 0.05]))
        assert np.all(q >= lim[:, 0] - 1e-12) and np.all(q <= lim[:, 1] + 1e-12)


def test_ik_single_step_moves_along_requested_direction(panda, ik) -> None:
    q = panda.home_q
    dx = np.array([0.0, 0.01, -0.005])
    q1 = ik.step(q, dx)
    moved = ik.position(q1) - ik.position(q)
    np.testing.assert_allclose(moved, dx, atol=5e-4)


# ----------------------------------------------------------------------------- closed loop
def _run_loop(panda, ik, cam, goal_base, beta, family="poly2", steps=300):
    """The paper's loop with oracle relative depth r = true camera z at each pixel."""
    reg = get_regressor(family)
    goal_uv, goal_z = cam.project(goal_base[None])
    ctrl = LQRController(Q=1.0, R=0.5, max_step_m=0.02)
    q = panda.home_q.copy()
    for _ in range(steps):
        tcp = ik.position(q)
        ee_uv, ee_z = cam.project(tcp[None])
        g = goal_from_pixel(cam, goal_uv[0], goal_z[0], beta, reg)  # eq. compute_goal
        x = state_from_keypoint(cam, ee_uv[0], ee_z[0], beta, reg)  # eq. state
        if np.linalg.norm(x - g) < 2e-4:
            break
        q = ik.step(q, ctrl.action(x, g))
    return q


def test_closed_loop_with_oracle_depth_reaches_pixel_goal(panda, ik) -> None:
    cam = _camera()
    goal = np.array([0.45, 0.25, 0.15])
    q = _run_loop(panda, ik, cam, goal, beta=[0.0, 1.0, 0.0])
    tcp = ik.position(q)
    assert np.linalg.norm(tcp - goal) < 2e-3
    uv_tcp, _ = cam.project(tcp[None])
    uv_goal, _ = cam.project(goal[None])
    assert np.linalg.norm(uv_tcp - uv_goal) < 1.0


def test_closed_loop_reaches_goal_despite_monotone_regressor_bias(panda, ik) -> None:
    # The paper lifts goal and state with the same regressor; with any monotone f the fixed
    # point x = g needs equal rays and equal r, i.e. the true goal, even when β is wrong.
    cam = _camera()
    goal = np.array([0.5, -0.2, 0.2])
    q = _run_loop(panda, ik, cam, goal, beta=[0.1, 1.2, -0.05])
    assert np.linalg.norm(ik.position(q) - goal) < 3e-3


def test_lqr_gain_is_solved_once_and_read_only() -> None:
    from kinedepth_viz.pickplace.control import LQRController, solve_lqr

    c = LQRController(Q=2.0, R=0.5)
    assert c.K is c.K
    np.testing.assert_array_equal(c.K, solve_lqr(2.0, 0.5))
    with pytest.raises(ValueError):
        c.K[0, 0] = 1.0
    assert dataclasses.replace(c, Q=1.0).K[0, 0] != c.K[0, 0]
