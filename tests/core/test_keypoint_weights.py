"""Per-keypoint weights on the Observation (``Observation.weight``: Σo_i / w_i), against truth computed another
way: the unweighted filter (all weights 1, bit for bit), the filter given the same noise as a per-keypoint Σo,
and the filter without the keypoint a tiny weight silences."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinedepth_viz.core.anchoring import AnchorFit
from kinedepth_viz.core.estimators.anchored import AnchoredEstimator
from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.types import Observation

BETA = np.array([0.05, -0.4, 1.6])  # poly2: Z in ~[0.6, 1.5] m for r in [0.5, 3]
M = 6
FAST_LSTM = dict(tau=3, hidden_size=16, mlp_hidden=16)

# the Kalman-family estimators that honour the weights, with the options that change their update
WEIGHTED = {
    "kf": ("kf", {}),
    "kf_full_sigma_o": ("kf", {"sigma_o": 0.03 * (np.eye(M) + 0.3 * (np.ones((M, M)) - np.eye(M)))}),
    "kf_disparity": ("kf_disparity", {"sigma_t": 1e-5}),
    "kf_disparity_relative": ("kf_disparity", {"noise_model": "relative", "sigma_rel": 1e-3, "huber": 2.0}),
    "hybrid": ("hybrid", FAST_LSTM),
}


def stream(seed: int, frames: int = 12) -> list[Observation]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(frames):
        r = rng.uniform(0.5, 3.0, M)
        vis = rng.random(M) > 0.15
        out.append(Observation(rel=r, depth_m=np.polyval(BETA, r) + rng.normal(0, 0.02, M), visible=vis))
    return out


def run(name: str, obs: list[Observation], **extra) -> list[tuple[np.ndarray, np.ndarray]]:
    est_name, kw = WEIGHTED[name]
    est = make_estimator(est_name, **{**kw, **extra})
    return [(b.mean, b.cov) for b in map(est.step, obs)]


@pytest.mark.parametrize("name", list(WEIGHTED))
def test_weights_all_one_give_the_unweighted_estimate_exactly(name: str) -> None:
    obs = stream(1)
    ones = [dataclasses.replace(o, weight=np.ones(M)) for o in obs]
    for (m0, c0), (m1, c1) in zip(run(name, obs), run(name, ones), strict=True):
        assert np.array_equal(m0, m1) and np.array_equal(c0, c1)


@pytest.mark.parametrize("name", ["kf", "kf_disparity"])
def test_weights_are_the_same_filter_as_a_per_keypoint_sigma_o(name: str) -> None:
    """Σo / w given as the (M,) per-keypoint Σo of the config: the same estimates."""
    rng = np.random.default_rng(2)
    w = rng.uniform(0.01, 1.0, M)
    obs = stream(3)
    weighted = run(name, [dataclasses.replace(o, weight=w) for o in obs])
    per_keypoint = run(name, obs, sigma_o=0.03 / w)
    for (m0, c0), (m1, c1) in zip(weighted, per_keypoint, strict=True):
        np.testing.assert_allclose(m0, m1, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(c0, c1, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", ["kf", "kf_full_sigma_o", "kf_disparity", "kf_disparity_relative"])
def test_a_keypoint_with_a_tiny_weight_is_nearly_removed(name: str) -> None:
    """Keypoint 2 at weight 1e-9 against the filter that never sees it (visible = False): the same β."""
    obs = stream(4)
    w = np.ones(M)
    w[2] = 1e-9
    tiny = run(name, [dataclasses.replace(o, weight=w) for o in obs])
    gone = run(name, [dataclasses.replace(o, visible=o.visible & (np.arange(M) != 2)) for o in obs])
    full = run(name, obs)
    for (m0, _), (m1, _) in zip(tiny, gone, strict=True):
        np.testing.assert_allclose(m0, m1, rtol=1e-6, atol=1e-8)
    assert not np.allclose(full[-1][0], gone[-1][0], rtol=1e-6, atol=1e-8)  # the keypoint did matter


def test_the_anchored_wrapper_passes_the_weights_to_its_filter() -> None:
    fit = AnchorFit(scale=1.3, shift=-0.2, cov=np.zeros((2, 2)), status="anchored", epoch=0)
    obs = [dataclasses.replace(o, anchor=fit) for o in stream(5)]
    w = np.linspace(0.05, 1.0, M)

    def betas(weight):
        est = AnchoredEstimator(make_estimator("kf_disparity", sigma_t=1e-5))
        return [est.step(dataclasses.replace(o, weight=weight)).mean for o in obs]

    inner = make_estimator("kf_disparity", sigma_t=1e-5, sigma_o=0.03 / w)
    ref = [inner.step(dataclasses.replace(o, rel=fit.to_reference(o.rel), anchor=None)).mean for o in obs]
    for b, r in zip(betas(w), ref, strict=True):  # in the frame's own r: (a / s, b - a d / s)
        np.testing.assert_allclose(b, [r[0] / 1.3, r[1] + r[0] * 0.2 / 1.3], rtol=1e-10)
    assert np.array_equal(betas(None)[-1], betas(np.ones(M))[-1])


@pytest.mark.parametrize("bad", [np.zeros(M), -np.ones(M), np.full(M, np.nan), np.ones(M - 1)])
def test_bad_weights_are_refused(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match="weight"):
        Observation(rel=np.ones(M), depth_m=np.ones(M), weight=bad)
