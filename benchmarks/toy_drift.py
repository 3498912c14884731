"""Toy MDE stream with drifting scale/shift: which estimator gives the best metric depth? Prints JSON.

The simulated depth model outputs disparity rel = s_t (1/Z)^γ + c_t + noise (mde.md: affine in
disparity, per-frame flicker with occasional jumps, gamma-like non-linearity). s_t follows a
log-random walk and c_t a random walk, both with rare jumps. Each frame has M = 7 robot keypoints
with depths in the arm's band [0.8, 1.5] m and kinematic depth o^i = Z^i + small noise, and 400
held-out scene pixels with depths uniform in [0.6, 1.8] m (so the fit also extrapolates).

Reported per method: mean absolute depth error on the held-out pixels (m), averaged over frames
(after a 5-frame warm-up) and seeds, also split into pixels inside the keypoints' band [0.8, 1.5] m
and outside it (extrapolation), plus the fraction of pixels where the model is undefined
(NaN, e.g. a r + b <= 0 for inverse_affine), which are excluded from the mean. Each method is run
at its defaults (paper values) and over a small Σt grid ("tuned": best on the same streams, so an
optimistic number).

Usage: ``.venv/bin/python benchmarks/toy_drift.py [--frames 600] [--seeds 5] [--with-lstm]``
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.regressors.registry import get_regressor
from kinedepth_viz.core.types import Observation


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    frames: int = 600
    keypoints: int = 7
    pixels: int = 400
    gamma: float = 1.05
    """Exponent of the disparity non-linearity."""
    scale0: float = 2.0
    shift0: float = 0.3
    scale_walk: float = 0.01
    """Std of the per-frame log-scale step."""
    shift_walk: float = 0.005
    """Std of the per-frame shift step (relative units)."""
    jump_prob: float = 0.02
    """Per-frame probability of a jump in scale and shift."""
    scale_jump: float = 0.15
    shift_jump: float = 0.1
    rel_noise: float = 0.01
    """Relative (multiplicative) noise of the MDE output."""
    obs_noise_m: float = 0.005
    """Std of the kinematic depth o^i (m)."""


def make_stream(cfg: ToyConfig, seed: int) -> list[tuple[Observation, np.ndarray, np.ndarray]]:
    """[(observation, held-out rel (pixels,), held-out depth (pixels,))] per frame."""
    rng = np.random.default_rng(seed)
    s, c = cfg.scale0, cfg.shift0
    frames = []
    for _ in range(cfg.frames):
        s *= np.exp(rng.normal(0, cfg.scale_walk))
        c += rng.normal(0, cfg.shift_walk)
        if rng.random() < cfg.jump_prob:
            s *= np.exp(rng.normal(0, cfg.scale_jump))
            c += rng.normal(0, cfg.shift_jump)

        def mde(z: np.ndarray, s: float = s, c: float = c) -> np.ndarray:  # this frame's scale and shift
            return (s * (1.0 / z) ** cfg.gamma + c) * (1.0 + rng.normal(0, cfg.rel_noise, z.shape))

        z_kp = rng.uniform(0.8, 1.5, cfg.keypoints)
        z_px = rng.uniform(0.6, 1.8, cfg.pixels)
        obs = Observation(rel=mde(z_kp), depth_m=z_kp + rng.normal(0, cfg.obs_noise_m, cfg.keypoints))
        frames.append((obs, mde(z_px), z_px))
    return frames


def evaluate(name: str, kw: dict, streams: list, warmup: int = 5) -> dict[str, float]:
    errs, errs_in, errs_out, undefined = [], [], [], []
    for stream in streams:
        est = make_estimator(name, **kw)
        reg = get_regressor(est.family)
        for t, (obs, rel_px, z_px) in enumerate(stream):
            b = est.step(obs)
            if t < warmup:
                continue
            pred = reg.apply(rel_px, b.mean)
            ok = np.isfinite(pred)
            undefined.append(1.0 - ok.mean())
            err = np.abs(pred - z_px)
            band = (z_px >= 0.8) & (z_px <= 1.5)  # the keypoints' depth band: interpolation
            if ok.any():
                errs.append(float(err[ok].mean()))
            if (ok & band).any():
                errs_in.append(float(err[ok & band].mean()))
            if (ok & ~band).any():
                errs_out.append(float(err[ok & ~band].mean()))
    return {
        "mae_m": float(np.mean(errs)),
        "mae_in_band_m": float(np.mean(errs_in)),
        "mae_out_of_band_m": float(np.mean(errs_out)),
        "undefined_frac": float(np.mean(undefined)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--with-lstm", action="store_true", help="also run lstm and hybrid (slow: ~25 ms/frame)")
    args = parser.parse_args()
    cfg = ToyConfig(frames=args.frames)
    streams = [make_stream(cfg, seed) for seed in range(args.seeds)]
    methods: dict[str, tuple[str, dict, list[dict]]] = {
        "kf": ("kf", {}, [{"sigma_t": q} for q in (0.5, 0.05, 5e-3, 5e-4, 5e-5)]),
        "kf_disparity": ("kf_disparity", {}, [{"sigma_t": q} for q in (0.5, 0.05, 5e-3, 5e-4, 5e-5)]),
        "lsq": ("lsq", {}, []),
        "lsq_inverse_affine": ("lsq", {"regressor": "inverse_affine"}, []),
        "affine": ("affine", {}, []),
    }
    if args.with_lstm:
        methods["lstm"] = ("lstm", {}, [])
        methods["hybrid"] = ("hybrid", {}, [])
    results: dict[str, dict] = {}
    for label, (name, kw, grid) in methods.items():
        entry = {"defaults": evaluate(name, kw, streams)}
        if grid:
            sweep = {json.dumps(g): evaluate(name, {**kw, **g}, streams) for g in grid}
            best = min(sweep, key=lambda k: sweep[k]["mae_m"])
            entry["sweep"] = sweep
            entry["tuned"] = {"config": json.loads(best), **sweep[best]}
        results[label] = entry
    ranking = sorted(results, key=lambda k: results[k]["defaults"]["mae_m"])
    ranking_tuned = sorted(results, key=lambda k: results[k].get("tuned", results[k]["defaults"])["mae_m"])
    print(
        json.dumps(
            {
                "config": dataclasses.asdict(cfg),
                "seeds": args.seeds,
                "results": results,
                "ranking_defaults": ranking,
                "ranking_tuned": ranking_tuned,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
