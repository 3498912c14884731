"""Speed of the estimation core; prints JSON.

- ms per ``step`` of each estimator at M = 7 keypoints (median over many steps after a warm-up);
- ms of the regressor + σ map (``pipeline.metric_depth``) on a 640x480 relative depth map;
- ms of the static-scene anchoring stage per 640x480 frame (``observe.robot_mask.RobotMask`` at the
  grid's resolution + ``core.anchoring.StaticAnchor.update``; the ``anchored`` source's per-frame work),
  on simulated frames of the default scenario (issue 16 target: <= 3 ms on 2 cores); beside it the
  temporal fusion of the static pixels (``core.fusion.StaticFusion.update``, the ``*_fused`` option),
  ``fusion_update_ms`` and ``total_with_fusion_median_ms`` (``--anchoring-only``: only these).

Usage: ``.venv/bin/python benchmarks/estimators.py [--steps N] [--repeat K]``. The machine load
(1-minute load average) is printed too: other processes change these numbers a lot.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from kinedepth_viz.core.estimators.registry import make_estimator
from kinedepth_viz.core.pipeline import metric_depth
from kinedepth_viz.core.types import BetaEstimate, Observation

TARGET_MS = {"kf": 0.3, "lstm": 25.0, "hybrid": 25.0, "metric_depth_640x480": 10.0, "anchoring_640x480": 3.0}


def bench_estimator(name: str, steps: int, warmup: int, m: int = 7) -> dict[str, float]:
    rng = np.random.default_rng(0)
    beta = np.array([0.05, -0.4, 1.6])
    obs = []
    for _ in range(warmup + steps):
        r = rng.uniform(0.5, 3.0, m)
        obs.append(Observation(rel=r, depth_m=np.polyval(beta, r) + rng.normal(0, 0.01, m)))
    est = make_estimator(name)
    times = []
    for i, o in enumerate(obs):
        t0 = time.perf_counter()
        est.step(o)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    t = np.array(times) * 1e3
    return {
        "median_ms": float(np.median(t)),
        "p10_ms": float(np.percentile(t, 10)),
        "p90_ms": float(np.percentile(t, 90)),
    }


def bench_map(repeat: int) -> dict[str, float]:
    rng = np.random.default_rng(1)
    rel = rng.uniform(0.0, 7.0, (480, 640)).astype(np.float32)
    A = rng.normal(size=(3, 3))
    est = BetaEstimate(mean=[0.05, -0.4, 1.6], cov=0.01 * (A @ A.T + np.eye(3)))
    out = {}
    for family, e in (
        ("poly2", est),
        ("inverse_affine", BetaEstimate(mean=[0.5, 0.3], cov=1e-4 * np.eye(2), family="inverse_affine")),
    ):
        metric_depth(rel, e)
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            metric_depth(rel, e)
            times.append(time.perf_counter() - t0)
        out[family] = float(np.median(times) * 1e3)
    return out


def bench_anchoring(repeat: int, frames: int = 6) -> dict[str, float]:
    from kinedepth_viz.core.anchoring import StaticAnchor
    from kinedepth_viz.core.fusion import StaticFusion
    from kinedepth_viz.observe.robot_mask import RobotMask
    from kinedepth_viz.sim.generate import Simulation
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    sim = Simulation(with_overrides(default_scenario(), frames=frames, width=640, height=480))
    shots = list(sim)
    mask_of, anchor, fusion = RobotMask(sim.robot), StaticAnchor(), StaticFusion()
    stride = anchor.stride(480, 640)
    t_mask, t_fit, t_fuse = [], [], []
    for i in range(repeat):
        f = shots[i % len(shots)]
        t0 = time.perf_counter()
        mask = mask_of(f.q, f.camera, stride=stride)
        t1 = time.perf_counter()
        fit = anchor.update(f.depth_rel, mask)
        t2 = time.perf_counter()
        fusion.update(f.depth_rel, fit, stride)  # the option of the fused presets (core.fusion)
        t3 = time.perf_counter()
        t_mask.append(t1 - t0)
        t_fit.append(t2 - t1)
        t_fuse.append(t3 - t2)
    total = np.add(t_mask, t_fit)
    return {
        "robot_mask_ms": float(np.median(t_mask) * 1e3),
        "anchor_update_ms": float(np.median(t_fit) * 1e3),
        "fusion_update_ms": float(np.median(t_fuse) * 1e3),
        "total_with_fusion_median_ms": float(np.median(total + np.asarray(t_fuse)) * 1e3),
        "total_median_ms": float(np.median(total) * 1e3),
        "total_p90_ms": float(np.percentile(total, 90) * 1e3),
        "grid_stride_px": stride,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=200, help="timed steps per cheap estimator")
    parser.add_argument("--lstm-steps", type=int, default=40, help="timed steps for lstm / hybrid")
    parser.add_argument("--repeat", type=int, default=30, help="repeats of the 640x480 map")
    parser.add_argument("--anchoring-only", action="store_true", help="time only the anchoring stage (and fusion)")
    args = parser.parse_args()
    if args.anchoring_only:
        load0 = os.getloadavg()[0]
        anch = bench_anchoring(args.repeat * 4)
        print(json.dumps({"loadavg_1min": [load0, os.getloadavg()[0]], "anchoring_640x480_ms": anch}, indent=2))
        return
    result: dict[str, object] = {
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "loadavg_1min": os.getloadavg()[0],
        },
        "keypoints": 7,
        "step_ms": {},
    }
    for name in ("kf", "kf_disparity", "lsq", "affine"):
        result["step_ms"][name] = bench_estimator(name, args.steps, warmup=20)
    for name in ("lstm", "hybrid"):
        result["step_ms"][name] = bench_estimator(name, args.lstm_steps, warmup=10)
    maps = bench_map(args.repeat)
    result["metric_depth_640x480_ms"] = maps
    anch = bench_anchoring(args.repeat * 4)
    result["anchoring_640x480_ms"] = anch
    result["targets_ms"] = TARGET_MS
    result["meets_targets"] = {
        "kf": result["step_ms"]["kf"]["median_ms"] <= TARGET_MS["kf"],
        "lstm": result["step_ms"]["lstm"]["median_ms"] <= TARGET_MS["lstm"],
        "hybrid": result["step_ms"]["hybrid"]["median_ms"] <= TARGET_MS["hybrid"],
        "metric_depth_640x480": maps["poly2"] <= TARGET_MS["metric_depth_640x480"],
        "anchoring_640x480": anch["total_median_ms"] <= TARGET_MS["anchoring_640x480"],
    }
    result["machine"]["loadavg_1min_after"] = os.getloadavg()[0]
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
