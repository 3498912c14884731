"""``AnchoredEstimator``: β converted between reference and frame coordinates exactly, flicker removed,
and the coordinate changes (re-anchoring, frames without an anchor) handled."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from kinedepth_viz.core.anchoring import AnchorFit
from kinedepth_viz.core.estimators.anchored import AnchoredEstimator, reparametrize
from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.regressors.registry import get_regressor
from kinedepth_viz.core.types import BetaEstimate, Observation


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


class Recorder:
    """A stateful inner estimator without ``set_state`` whose β is a fixed function of every r it was given
    (poly2, nonlinear in r): what it outputs after a change of coordinates tells which coordinates it got."""

    family = "poly2"

    def __init__(self) -> None:
        self.resets = 0
        self.reset()

    def reset(self) -> None:
        self.resets += 1
        self.seen: list[np.ndarray] = []

    def step(self, obs: Observation) -> BetaEstimate:
        self.seen.append(obs.rel.copy())
        past = np.concatenate(self.seen)
        beta = np.array([0.1 * past.mean(), 1.0 + 0.05 * obs.rel.mean(), 0.2 * past.std() + 0.01 * len(self.seen)])
        cov = np.diag([1e-3, 2e-3, 3e-3]) + 1e-4 * past.std()
        return BetaEstimate(mean=beta, cov=cov, family="poly2", num_used=obs.num_keypoints)


def bridged_sequence(T: int = 30, seed: int = 5):
    """Keypoints in the first reference's coordinates x; references replaced at frames 10 and 20 with the
    bridges (1.25, -0.15) and (0.8, 0.3) (r_new = s_b r_old + d_b, exactly), each frame flickering about
    its reference. Returns x, the frames' own r and their anchor fits."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.5, 2.0, (T, 5))
    bridges = {10: (1.25, -0.15), 20: (0.8, 0.3)}
    ref, epoch, rel, fits = x.copy(), 0, np.empty_like(x), []
    for t in range(T):
        if t in bridges:
            epoch += 1
        for b_t, (sb, db) in bridges.items():  # x in the coordinates of this frame's reference
            if t >= b_t:
                ref[t] = sb * ref[t] + db
        s, d = (1.0, 0.0) if t in bridges else (np.exp(0.1 * rng.standard_normal()), 0.1 * rng.standard_normal())
        rel[t] = s * ref[t] + d
        status = "reanchored" if t in bridges else "anchored"
        fits.append(fit(s, d, epoch=epoch, status=status, bridge=bridges.get(t)))
    return x, rel, fits


def test_an_inner_without_set_state_sees_its_own_coordinates_across_two_bridges() -> None:
    """Truth by another way: the same inner fed the first reference's coordinates x directly, no anchoring.
    Two bridges with scale and shift make the order of composition matter."""
    x, rel, fits = bridged_sequence()
    wrapped, plain = AnchoredEstimator(Recorder()), Recorder()
    resets = wrapped.inner.resets  # after the wrapper's own reset at construction
    reg = get_regressor("poly2")
    for t in range(len(x)):
        out = wrapped.step(Observation(rel=rel[t], depth_m=np.ones(5), anchor=fits[t]))
        ref = plain.step(Observation(rel=x[t], depth_m=np.ones(5)))
        assert np.allclose(wrapped.inner.seen[-1], x[t], rtol=1e-12, atol=1e-12)
        # the output in the frame's own r predicts what the inner predicts in its coordinates, mean and variance
        assert np.allclose(reg.apply(rel[t], out.mean), reg.apply(x[t], ref.mean), rtol=1e-12, atol=1e-12)
        H, H_ref = reg.design(rel[t]), reg.design(x[t])
        var, var_ref = np.einsum("ij,jk,ik->i", H, out.cov, H), np.einsum("ij,jk,ik->i", H_ref, ref.cov, H_ref)
        assert np.allclose(var, var_ref, rtol=1e-10, atol=1e-14)
    assert wrapped.inner.resets == resets and wrapped.num_reanchored == 2  # never reset after construction
    assert np.allclose(wrapped.inner_map, (1.25 * 0.8, 0.3 + 0.8 * -0.15), rtol=1e-12)


@pytest.mark.parametrize("why", ["no bridge", "use_bridge=False", "unavailable frame"])
def test_an_inner_without_set_state_is_reset_where_there_is_no_bridge(why: str) -> None:
    x, rel, fits = bridged_sequence()
    nan = float("nan")
    if why == "no bridge":
        fits[10] = dataclasses.replace(fits[10], bridge=None)
    if why == "unavailable frame":  # the frame before the bump has no anchor: no map to the inner's coordinates
        fits[9] = AnchorFit(nan, nan, np.full((2, 2), nan), "unavailable", 0, reason="all relative depth NaN")
    est = AnchoredEstimator(Recorder(), use_bridge=why != "use_bridge=False")
    resets = est.inner.resets
    for t in range(15):
        est.step(Observation(rel=rel[t], depth_m=np.ones(5), anchor=fits[t]))
    # reset at the bump; with the unavailable frame also there (it is stepped in its own r)
    assert est.inner.resets - resets == (2 if why == "unavailable frame" else 1)
    # after the reset the inner works in the new reference's coordinates (identity map), not in x's
    ref_10 = 1.25 * x[10:15] - 0.15
    assert est.inner_map == (1.0, 0.0)
    assert np.allclose(np.array(est.inner.seen), ref_10, rtol=1e-12)


def drifting_scene(T: int, T0: int, bump: bool, bridge: bool = True):
    """Keypoints moving smoothly, metric depth z = 0.8 r_ref + 0.2, the depth model's scale and shift drifting
    smoothly (so β in the frame's own r is continuous); at frame T0 (if ``bump``) a re-anchoring: that frame
    becomes the reference, exactly s_T0 r_ref + d_T0 (the bridge), and later frames are fitted to it."""
    t = np.arange(T)
    z = 1.2 + 0.3 * np.sin(0.1 * t[:, None] + np.linspace(0.0, 3.0, 6)[None])
    s, d = 1.1 + 0.003 * t, 0.05 + 0.002 * t
    rel = s[:, None] * (z - 0.2) / 0.8 + d[:, None]
    S, D = s[T0], d[T0]
    fits = []
    for k in range(T):
        if not bump or k < T0:
            fits.append(fit(s[k], d[k]))
        elif k == T0:
            fits.append(fit(1.0, 0.0, epoch=1, status="reanchored", bridge=(S, D) if bridge else None))
        else:  # r = s r_ref + d = (s / S) r_new + d - s D / S
            fits.append(fit(s[k] / S, d[k] - s[k] * D / S, epoch=1))
    return z, rel, fits


SMALL_NET = {"hidden_size": 16, "mlp_hidden": 16, "tau": 5, "seed": 0}


@pytest.mark.parametrize("name, options", [("lstm", {}), ("lstm", {"input": "joint"}), ("hybrid", {})])
def test_a_network_keeps_training_across_a_bridged_reanchoring(name: str, options: dict) -> None:
    """A real (small, seeded) LSTM / hybrid: across the bridge it is not reset (Adam's step count grows, the
    net and hidden state are the ones from before), its output β in the frame's own r is continuous, and
    equal to the run of the same sequence without any re-anchoring (the truth the bridge should reproduce)."""
    T, T0 = 40, 25
    runs = {}
    for case in ("no bump", "bridged", "reset"):
        est = AnchoredEstimator(make_estimator(name, **SMALL_NET, **options))
        z, rel, fits = drifting_scene(T, T0, bump=case != "no bump", bridge=case == "bridged")
        betas = []
        for t in range(T):
            if t == T0:
                lstm = est.inner.lstm if name == "hybrid" else est.inner
                net, h = lstm.net, lstm._h.clone()
            betas.append(est.step(Observation(rel=rel[t], depth_m=z[t], anchor=fits[t])).mean)
        runs[case] = np.array(betas)
        opt = lstm.optimizer
        steps = opt.state[next(iter(lstm.net.parameters()))]["step"]
        if case == "bridged":
            assert lstm.net is net and int(steps) == T * SMALL_NET["tau"]  # every frame's training kept
            assert torch.count_nonzero(h) > 0 and lstm._h is not None
        if case == "reset":
            assert lstm.net is not net and int(steps) == (T - T0) * SMALL_NET["tau"]
    reg = get_regressor("poly2")
    for t in range(T):  # the bridged run predicts what the run without a re-anchoring predicts
        assert np.allclose(reg.apply(rel[t], runs["bridged"][t]), reg.apply(rel[t], runs["no bump"][t]), atol=1e-6)
    jump = {c: np.linalg.norm(np.diff(b, axis=0), axis=1) for c, b in runs.items()}
    before = jump["bridged"][T0 - 4 : T0 - 1].min()  # β's change per frame before the bump, from the drift
    assert jump["bridged"][T0 - 1] < 1.5 * before  # continuous across the bump ...
    assert jump["reset"][T0 - 1] > 10 * before  # ... where a reset network jumps


def test_lstm_inner_is_reset_on_a_new_reference_without_bridge() -> None:
    z, r, s, d = scene(6, seed=3)
    est = AnchoredEstimator(make_estimator("lstm", **SMALL_NET))
    for t in range(3):
        est.step(Observation(rel=r[t], depth_m=z[t], anchor=fit(s[t], d[t])))
    net = est.inner.net
    out = est.step(Observation(rel=r[3], depth_m=z[3], anchor=fit(1.0, 0.0, epoch=1, status="reanchored")))
    assert np.all(np.isfinite(out.mean)) and est.num_reanchored == 1
    assert est.inner.net is not net and est.inner_map == (1.0, 0.0)
