"""``AnchoredEstimator``: β converted between reference and frame coordinates exactly, flicker removed,
and the coordinate changes (re-anchoring, frames without an anchor) handled."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinedepth_viz.core.anchoring import AnchorFit
from kinedepth_viz.core.estimators.anchored import AnchoredEstimator, reparametrize
from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.regressors.registry import get_regressor
from kinedepth_viz.core.types import Observation


@pytest.mark.parametrize("family", ["poly2", "linear", "inverse_affine"])
def test_reparametrize_is_the_change_of_variable(family: str) -> None:
    rng = np.random.default_rng(0)
    reg = get_regressor(family)
    beta_ref = {"poly2": [0.3, -0.8, 2.1], "linear": [-0.7, 2.0], "inverse_affine": [0.4, 0.05]}[family]
    s, d = 1.3, -0.2
    r = rng.uniform(0.5, 2.0, 50)
    direct = reg.apply((r - d) / s, beta_ref)
    via = reg.apply(r, reparametrize(family, s, d) @ np.asarray(beta_ref))
    assert np.allclose(via, direct, rtol=1e-12)


def test_unsupported_family_is_refused_up_front() -> None:
    with pytest.raises(ValueError, match="survives an affine change"):
        reparametrize("log", 1.0, 0.0)


def fit(s: float, d: float, epoch: int = 0, status: str = "anchored", bridge=None) -> AnchorFit:
    return AnchorFit(
        s, d, np.zeros((2, 2)), status, epoch, inlier_frac=1.0, residual=0.0, static_frac=1.0, bridge=bridge
    )


def scene(T: int, seed: int = 0):
    """Keypoints at known depths; the depth model's per-frame scale/shift flickers by 10 %."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.8, 1.6, (T, 6))
    s = np.exp(0.1 * rng.standard_normal(T))
    d = 0.1 * rng.standard_normal(T)
    r = s[:, None] * (2.5 / z + 0.3) + d[:, None]
    return z, r, s, d


def test_anchoring_removes_the_flicker_a_slow_filter_cannot_follow() -> None:
    z, r, s, d = scene(80)
    plain = make_estimator("kf_disparity", sigma_t=1e-6)
    anchored = AnchoredEstimator(make_estimator("kf_disparity", sigma_t=1e-6))
    reg = get_regressor("inverse_affine")
    err = {"plain": [], "anchored": []}
    for t in range(len(z)):
        obs = Observation(rel=r[t], depth_m=z[t])
        for name, est, o in (
            ("plain", plain, obs),
            ("anchored", anchored, dataclasses.replace(obs, anchor=fit(s[t], d[t]))),
        ):
            beta = est.step(o).mean
            err[name].append(np.abs(reg.apply(r[t], beta) - z[t]).mean())
    late = slice(40, None)
    assert np.mean(err["anchored"][late]) < 1e-3  # exact data: the one relation is recovered
    assert np.mean(err["plain"][late]) > 20 * np.mean(err["anchored"][late])


def test_reanchoring_starts_the_inner_state_from_the_last_output_widened() -> None:
    z, r, s, d = scene(30, seed=1)
    runs = {}
    for status in ("reanchored", "reference"):  # a new reference, with and without the widening
        est = AnchoredEstimator(make_estimator("kf_disparity", sigma_t=1e-6))
        for t in range(20):
            est.step(Observation(rel=r[t], depth_m=z[t], anchor=fit(s[t], d[t])))
        # frame 20 is the new reference (s = 1, d = 0 in its own coordinates)
        out = est.step(Observation(rel=r[20], depth_m=z[20], anchor=fit(1.0, 0.0, epoch=1, status=status)))
        runs[status] = (est, out)
    (widened, w_out), (kept, k_out) = runs["reanchored"], runs["reference"]
    assert widened.num_reanchored == 1 and kept.num_reanchored == 0
    assert np.trace(w_out.cov) > 1.05 * np.trace(k_out.cov)  # the widened prior, after one update
    # either way the prediction on frame 20 is close: the last β in frame-20 coordinates, up to one flicker
    reg = get_regressor("inverse_affine")
    for out in (w_out, k_out):
        assert np.abs(reg.apply(r[20], out.mean) - z[20]).max() < 0.3


def test_a_bridged_reanchoring_follows_a_jump_of_beta_the_last_output_does_not() -> None:
    """At frame 40 the camera is bumped and the depth model jumps, r -> 1.3 r - 0.1 on the whole image, so
    β in the frame's own r jumps by 30 %. The anchor re-anchors and bridges the old reference to the new
    one (``AnchorFit.bridge``); the analytic β of every frame is known from the construction."""
    rng = np.random.default_rng(4)
    T, T0, S, D, alpha, c = 80, 40, 1.3, -0.1, 2.5, 0.3
    z = rng.uniform(0.8, 1.6, (T, 6))
    o = z * (1 + 0.01 * rng.standard_normal(z.shape))  # 1 % depth noise: a slow filter needs many frames
    s = np.exp(0.05 * rng.standard_normal(T))
    d = 0.05 * rng.standard_normal(T)
    s[T0], d[T0] = 1.0, 0.0  # frame 40 is the new reference
    ref = alpha / z + c  # the reference's r: 1/z = (r_ref - c) / alpha
    ref[T0:] = S * ref[T0:] + D  # the new reference, seen after the jump
    r = s[:, None] * ref + d[:, None]
    jump = np.where(np.arange(T) >= T0, S, 1.0)
    shift = np.where(np.arange(T) >= T0, D, 0.0)
    # analytic β of frame t in its own r: r = s_t (j (alpha/z + c) + D_t) + d_t, solved for 1/z
    a_true = 1.0 / (s * jump * alpha)
    b_true = -(d + s * shift + s * jump * c) * a_true
    rel_err = {}
    for bridged in (True, False):
        est = AnchoredEstimator(make_estimator("kf_disparity", sigma_t=1e-6), use_bridge=bridged)
        err = []
        for t in range(T):
            f = fit(s[t], d[t], epoch=int(t >= T0))
            if t == T0:
                f = fit(1.0, 0.0, epoch=1, status="reanchored", bridge=(S, D))
            beta = est.step(Observation(rel=r[t], depth_m=o[t], anchor=f)).mean
            err.append(max(abs(beta[0] / a_true[t] - 1), abs(beta[1] - b_true[t]) / a_true[t]))
        rel_err[bridged] = np.array(err)
    new, old = rel_err[True], rel_err[False]
    assert new[T0 - 5 : T0].max() < 0.02 and old[T0 - 5 : T0].max() < 0.02  # the same up to the bump
    N = 3
    assert new[T0 : T0 + N].max() < 0.02  # the bridged state is right from the bump frame on
    assert old[T0 : T0 + N].min() > 0.05  # the last output is one jump away ...
    assert old[-10:].min() > 0.015 and new[-10:].max() < 0.015  # ... and still off 40 frames later


def test_without_a_usable_anchor_it_runs_as_the_inner_estimator() -> None:
    z, r, _, _ = scene(10, seed=2)
    nan = float("nan")
    none = AnchorFit(nan, nan, np.full((2, 2), nan), "unavailable", -1, reason="no static pixels")
    plain = make_estimator("kf", sigma_t=1e-4)
    wrapped = AnchoredEstimator(make_estimator("kf", sigma_t=1e-4))
    for t in range(10):
        a = plain.step(Observation(rel=r[t], depth_m=z[t]))
        b = wrapped.step(Observation(rel=r[t], depth_m=z[t], anchor=none))
        assert np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov)
    assert wrapped.num_unanchored == 10


def test_an_observation_without_anchor_is_a_clear_error() -> None:
    est = AnchoredEstimator(make_estimator("kf"))
    with pytest.raises(ValueError, match=r"anchor=True"):
        est.step(Observation(rel=[1.0], depth_m=[1.0]))


def test_lstm_inner_is_reset_on_a_new_reference() -> None:
    z, r, s, d = scene(6, seed=3)
    est = AnchoredEstimator(make_estimator("lstm"))
    for t in range(3):
        est.step(Observation(rel=r[t], depth_m=z[t], anchor=fit(s[t], d[t])))
    out = est.step(Observation(rel=r[3], depth_m=z[3], anchor=fit(1.0, 0.0, epoch=1, status="reanchored")))
    assert np.all(np.isfinite(out.mean)) and est.num_reanchored == 1
