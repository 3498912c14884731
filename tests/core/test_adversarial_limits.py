"""The limits of ``core.limits`` hold where they are promised: Σ magnitudes for every estimator, the
keypoints of an observation, camera sizes; a scalar or diagonal Σo never builds an M x M matrix, and
gives the numbers of the dense update; the hybrid takes Σo as a scalar, a diagonal or a full matrix."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.estimators.kalman import kalman_update
from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.limits import MAX_KEYPOINTS, LimitError
from kinedepth_viz.core.types import Observation

BETA = np.array([0.05, -0.4, 1.6])


def observation(m: int, seed: int = 0) -> Observation:
    rng = np.random.default_rng(seed)
    r = rng.uniform(0.5, 2.5, m)
    return Observation(rel=r, depth_m=np.polyval(BETA, r) + rng.normal(0, 0.01, m))


# ----------------------------------------------------------------------------- Σ magnitudes
@pytest.mark.parametrize(
    "name, option",
    [
        ("kf", "sigma0"),
        ("kf", "sigma_t"),
        ("kf", "sigma_o"),
        ("kf_disparity", "sigma0"),
        ("kf_disparity", "sigma_t"),
        ("kf_disparity", "sigma_o"),
        ("kf_disparity", "jump_cov"),
        ("hybrid", "sigma0"),
        ("hybrid", "sigma_t"),
        ("hybrid", "sigma_o"),
        ("hybrid", "sigma_o_kf"),
        ("lstm", "sigma0"),
        ("lstm", "sigma_o"),
        ("lsq", "sigma0"),
        ("lsq", "sigma_o"),
        ("affine", "sigma_o"),
    ],
)
def test_huge_covariances_are_refused_in_one_line(name, option):
    with pytest.raises(LimitError) as e:
        make_estimator(name, **{option: 1e308})
    assert str(e.value) == f"{option}: entry 1e+308 beyond the limit |Σ| <= 1e+06"


def test_the_largest_allowed_covariance_still_gives_finite_estimates():
    for name in ("kf", "kf_disparity", "hybrid"):
        est = make_estimator(name, sigma0=1e6, sigma_t=1e6)
        b = est.step(observation(7))
        assert np.all(np.isfinite(b.mean)) and np.all(np.isfinite(b.cov)), name


# ----------------------------------------------------------------------------- keypoints, cameras
def test_too_many_keypoints_are_refused_before_anything_is_built():
    observation(MAX_KEYPOINTS)
    with pytest.raises(LimitError, match=f"observation: {MAX_KEYPOINTS + 1} keypoints beyond the limit of 16384"):
        Observation(rel=np.ones(MAX_KEYPOINTS + 1), depth_m=np.ones(MAX_KEYPOINTS + 1))


def test_keypoint_spec_with_too_many_keypoints_is_refused():
    from kinedepth_viz.robot.keypoint_spec import parse_keypoint_spec

    entry = '[[keypoint]]\nname = "k{}"\nlink = "base_link"\noffset_m = [0, 0, 0]\n'
    text = "".join(entry.format(i) for i in range(MAX_KEYPOINTS + 1))
    with pytest.raises(LimitError, match="spec.toml: 16385 keypoints beyond the limit of 16384"):
        parse_keypoint_spec(text, source="spec.toml")


@pytest.mark.parametrize(
    "width, height, message",
    [
        (100_000, 100_000, "camera: image size 100000x100000 px outside the limits (each side 1..8192 px)"),
        (8192, 8192, "camera: image size 8192x8192 px = 64.0 Mpx beyond the limit of 16 Mpx"),
        (0, 240, "camera: image size 0x240 px outside the limits"),
    ],
)
def test_camera_size_limits(width, height, message):
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    PinholeCamera(K=K, width=4096, height=4096, T_cam_base=np.eye(4))  # the largest allowed
    with pytest.raises(LimitError) as e:
        PinholeCamera(K=K, width=width, height=height, T_cam_base=np.eye(4))
    assert str(e.value).startswith(message)


# ----------------------------------------------------------------------------- the diagonal Σo path
def test_diagonal_update_equals_the_dense_update():
    rng = np.random.default_rng(5)
    for n in (1, 3, 40, 300):
        A = rng.normal(size=(3, 3))
        P = A @ A.T + 0.1 * np.eye(3)
        x, H, z = rng.normal(size=3), rng.normal(size=(n, 3)), rng.normal(size=n)
        r = rng.uniform(0.01, 0.1, n)
        x_d, P_d, nis_d = kalman_update(x, P, z, H, np.diag(r))
        x_v, P_v, nis_v = kalman_update(x, P, z, H, r)
        np.testing.assert_allclose(x_v, x_d, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(P_v, P_d, rtol=1e-9, atol=1e-12)
        assert nis_v == pytest.approx(nis_d, rel=1e-9)


@pytest.mark.parametrize("name", ["kf", "kf_disparity", "hybrid", "lsq", "affine"])
def test_scalar_sigma_o_never_builds_an_m_by_m_matrix(name):
    """4096 keypoints: an M x M float64 matrix is 128 MiB; the whole step stays far below."""
    m = 4096
    est = make_estimator(name, sigma_o=0.03)
    obs = observation(m)
    est.step(obs)  # warm-up (torch's first allocations for the hybrid)
    tracemalloc.start()
    try:
        b = est.step(obs)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.all(np.isfinite(b.mean)) and b.num_used == m
    assert peak < 16 * 2**20, f"{name}: {peak / 2**20:.0f} MiB at the step's peak"


def test_hybrid_takes_sigma_o_as_scalar_diagonal_or_full_matrix():
    """The same Σo three ways gives the same estimates; a per-keypoint diagonal is used as given."""
    stream = [observation(7, seed=k) for k in range(4)]

    def run(**kw) -> np.ndarray:
        est = make_estimator("hybrid", tau=3, **kw)
        return np.array([est.step(o).mean for o in stream])

    scalar = run(sigma_o=0.03)
    np.testing.assert_allclose(run(sigma_o=[0.03] * 7), scalar, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(run(sigma_o=0.03 * np.eye(7)), scalar, rtol=1e-9, atol=1e-12)
    # a per-keypoint Σo for the Kalman update: the posterior is the kalman_update of that R
    v = np.linspace(0.01, 0.1, 7)
    est = make_estimator("hybrid", tau=3, sigma_o=0.03, sigma_o_kf=v)
    lstm = make_estimator("lstm", tau=3, sigma_o=0.03)
    prior = lstm.step(stream[0]).mean
    H = np.stack([stream[0].rel ** 2, stream[0].rel, np.ones(7)], axis=1)
    x, _, _ = kalman_update(prior, 0.5 * np.eye(3), stream[0].depth_m, H, np.diag(v))
    np.testing.assert_allclose(est.step(stream[0]).mean, x, rtol=1e-6, atol=1e-9)
