"""Multi-trajectory benchmark: the paper's Table I (keypoint and scene error) as mean ± std over seeds.

Where it sits: on top of ``evaluation`` (metrics, oracles) and ``sim.generate.Simulation`` (frames
rendered in memory, never written). ``run_benchmark`` simulates the default scenario with seeds
S..S+N-1, steps every method through each trajectory and scores every frame: per-keypoint error
|Ẑ(γ^i) - Z_gt(γ^i)| and scene error over ``TaskRegion``; a trajectory's number is the mean over
its frames, the table's the mean ± std over trajectories. ``report.write_report`` turns the result
into markdown and PNG figures (the CLI's ``benchmark``).

Methods are the named presets of ``presets.METHODS``. Errors are always scored at the M keypoints of
``KeypointProjector``, whatever a method observes.

Parallelism: one trajectory per task on a ``spawn`` process pool; every worker sets torch to one
thread. A trajectory's result depends only on its seed, so the output is the same for any
``workers``.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import platform
import time
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..presets import METHODS, ORACLES, check_methods, default_methods, make_method
from ..robot.model import default_robot
from .metrics import (
    TaskRegion,
    keypoint_abs_errors,
    oracle_depth,
    sample_nearest,
    scene_abs_error,
)

__all__ = ["run_benchmark", "run_trajectory"]




def run_trajectory(
    seed: int,
    methods: Sequence[str],
    *,
    frames: int = 90,
    width: int = 320,
    height: int = 240,
    surface_samples: int = 256,
    region: TaskRegion | None = None,
    correlation_frame: int | None = None,
    correlation_samples: int = 3000,
) -> dict[str, Any]:
    """Simulate the default scenario with ``seed`` and score every method and oracle on each frame.

    Returns:
        ``{"seed", "frames", "keypoint_names", "scene_error_m": {name: (T,)}, "coverage": {name: (T,)},
        "keypoint_error_m": {name: (T, M)}, "keypoint_pred_m": {name: (T, M)}, "keypoint_gt_m": (T, M),
        "seconds": {name}, "correlation": {...} or None}`` with numpy arrays (NaN where not scored).
    """
    from ..core.pipeline import metric_depth
    from ..observe.sources import ObservationSources, SupportPlane
    from ..robot.keypoint_spec import load_keypoint_spec
    from ..sim.generate import Simulation
    from ..sim.scenario import default_scenario, with_overrides

    methods = check_methods(methods)
    region = TaskRegion() if region is None else region
    scenario = with_overrides(default_scenario(), frames=frames, seed=seed, width=width, height=height)
    sim = Simulation(scenario, robot=default_robot())
    spec = load_keypoint_spec(sim.keypoints_path(), link_names=sim.robot.link_names)
    observer = ObservationSources(sim.robot, spec, {METHODS[m].observation for m in methods},
                                  plane=SupportPlane.from_table(sim.scenario.table),
                                  surface_rng=np.random.default_rng([seed, 1]), plane_rng=np.random.default_rng([seed, 3]),
                                  surface_samples=surface_samples)
    estimators = {m: make_method(m)[0] for m in methods}
    for est in estimators.values():
        est.reset()
    names = methods + list(ORACLES)
    T, M = len(sim), len(spec)
    scene = {m: np.full(T, np.nan) for m in names}
    cover = {m: np.zeros(T) for m in names}
    kp_err = {m: np.full((T, M), np.nan) for m in names}
    kp_pred = {m: np.full((T, M), np.nan) for m in names}
    kp_gt = np.full((T, M), np.nan)
    seconds = {m: 0.0 for m in names}
    corr = None
    corr_frame = T // 2 if correlation_frame is None else min(correlation_frame, T - 1)
    for i, frame in enumerate(sim):
        sources = observer.observe(frame.q, frame.camera, frame.depth_rel)
        obs, surf = sources["keypoints"], sources.get("surface")
        mask = region.mask(frame.camera, frame.depth_gt_m)
        vis_gt = np.where(obs.visible, sample_nearest(frame.depth_gt_m, obs.uv_px), np.nan)
        kp_gt[i] = np.where(np.isfinite(vis_gt), vis_gt, np.nan)
        betas: dict[str, tuple[str, list[float]]] = {}
        for m in names:
            t0 = time.perf_counter()
            if m in ORACLES:
                try:
                    pred, beta = oracle_depth(frame.depth_rel, frame.depth_gt_m, mask, ORACLES[m])
                    betas[m] = (ORACLES[m], [float(b) for b in beta])
                except ValueError:  # empty region: nothing to fit
                    pred = np.full(frame.depth_rel.shape, np.nan)
            else:
                est = estimators[m].step(sources[METHODS[m].observation])
                pred, _ = metric_depth(frame.depth_rel, est)
                betas[m] = (est.family, [float(b) for b in est.mean])
            seconds[m] += time.perf_counter() - t0
            err = keypoint_abs_errors(pred, frame.depth_gt_m, obs.uv_px, obs.visible)
            kp_err[m][i] = err
            kp_pred[m][i] = np.where(obs.visible, sample_nearest(pred, obs.uv_px), np.nan)
            scene[m][i], cover[m][i] = scene_abs_error(pred, frame.depth_gt_m, mask)
        if i == corr_frame:
            corr = _correlation_sample(frame, mask, obs, surf, betas, correlation_samples, seed)
    return {
        "seed": int(seed), "frames": T, "keypoint_names": [k.name for k in spec],
        "scene_error_m": scene, "coverage": cover, "keypoint_error_m": kp_err, "keypoint_pred_m": kp_pred,
        "keypoint_gt_m": kp_gt, "seconds": seconds, "correlation": corr,
    }  # fmt: skip


def _correlation_sample(frame, mask, obs, surf, betas, n: int, seed: int) -> dict[str, Any]:
    """(r, Z_gt) of a random subset of the region's pixels, the observations and every β of one frame."""
    rel = frame.depth_rel[mask].astype(np.float64)
    gt = frame.depth_gt_m[mask].astype(np.float64)
    if rel.size > n:
        keep = np.random.default_rng([seed, 2]).choice(rel.size, size=n, replace=False)
        rel, gt = rel[keep], gt[keep]
    v = obs.valid
    out = {
        "frame": int(frame.index), "rel": rel.tolist(), "depth_gt_m": gt.tolist(),
        "keypoint_rel": obs.rel[v].tolist(), "keypoint_depth_m": obs.depth_m[v].tolist(),
        "surface_rel": [], "surface_depth_m": [],
        "betas": {m: {"family": f, "beta": b} for m, (f, b) in betas.items()},
    }  # fmt: skip
    if surf is not None:
        sv = surf.valid
        out["surface_rel"], out["surface_depth_m"] = surf.rel[sv].tolist(), surf.depth_m[sv].tolist()
    return out


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def _task(args: tuple[int, tuple[str, ...], dict[str, Any]]) -> dict[str, Any]:
    seed, methods, kw = args
    return run_trajectory(seed, methods, **kw)


def _mean_std(x: np.ndarray) -> tuple[float | None, float | None]:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None, None
    return float(x.mean()), float(x.std())


def run_benchmark(
    methods: Sequence[str] | None = None,
    *,
    trajectories: int = 25,
    seed: int = 0,
    frames: int = 90,
    width: int = 320,
    height: int = 240,
    surface_samples: int = 256,
    workers: int = 1,
    region: TaskRegion | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Every method and both oracles on ``trajectories`` simulated trajectories (seeds seed, seed+1, ...).

    Returns:
        JSON-ready dict: ``config``, ``machine``, ``wall_s``, ``keypoint_names``, ``methods``
        ({name: {"scene_error_m", "scene_error_std_m", "keypoint_error_m" [M], "keypoint_error_std_m"
        [M], "coverage", "ms_per_frame", "per_trajectory_scene_error_m" [N], "description"}}, mean ±
        std across trajectories of each trajectory's mean over frames), ``traces`` (per-frame scene
        error, mean over trajectories; keypoint depth of the first trajectory) and ``correlation``.
    """
    from tqdm import tqdm

    methods = check_methods(default_methods() if methods is None else methods)
    if trajectories < 1 or frames < 1 or workers < 1 or seed < 0:
        raise ValueError(f"need trajectories, frames, workers >= 1 and seed >= 0; got "
                         f"{trajectories}, {frames}, {workers}, {seed}")
    kw = dict(frames=frames, width=width, height=height, surface_samples=surface_samples, region=region)
    tasks = [(seed + k, tuple(methods), kw) for k in range(trajectories)]
    t0 = time.perf_counter()
    bar = tqdm(total=trajectories, desc="benchmark", unit="traj", disable=not progress, dynamic_ncols=True)
    results: list[dict[str, Any]] = []
    if workers == 1:
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for t in tasks:
                results.append(_task(t))
                bar.update()
        finally:
            torch.set_num_threads(threads)
    else:
        # one BLAS/OpenMP thread per worker: the children read these when they import numpy/torch
        saved = {k: os.environ.get(k) for k in _THREAD_VARS}
        os.environ.update({k: "1" for k in _THREAD_VARS})
        try:
            with mp.get_context("spawn").Pool(min(workers, trajectories), initializer=_init_worker) as pool:
                for res in pool.imap_unordered(_task, tasks):
                    results.append(res)
                    bar.update()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    bar.close()
    wall = time.perf_counter() - t0
    results.sort(key=lambda r: r["seed"])
    return _aggregate(results, methods, wall_s=wall, config={
        "trajectories": trajectories, "seed": seed, "frames": frames, "width": width, "height": height,
        "surface_samples": surface_samples, "workers": workers,
        "region": dataclasses.asdict(region or TaskRegion()),
    })  # fmt: skip


def _aggregate(results: list[dict[str, Any]], methods: list[str], *, wall_s: float, config: dict) -> dict[str, Any]:
    names = methods + list(ORACLES)
    M = len(results[0]["keypoint_names"])
    out_methods: dict[str, Any] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices -> NaN -> null
        for m in names:
            per_traj = np.array([np.nanmean(r["scene_error_m"][m]) for r in results])
            kp = np.array([np.nanmean(r["keypoint_error_m"][m], axis=0) for r in results]).reshape(-1, M)
            cov = np.array([np.mean(r["coverage"][m]) for r in results])
            n_frames = sum(r["frames"] for r in results)
            mean, std = _mean_std(per_traj)
            kp_ms = [_mean_std(kp[:, j]) for j in range(M)]
            out_methods[m] = {
                "description": METHODS[m].description if m in METHODS else f"{ORACLES[m]} fitted to the frame's GT",
                "oracle": m in ORACLES,
                "scene_error_m": mean, "scene_error_std_m": std,
                "keypoint_error_m": [a for a, _ in kp_ms], "keypoint_error_std_m": [b for _, b in kp_ms],
                "coverage": float(cov.mean()),
                "ms_per_frame": 1000.0 * sum(r["seconds"][m] for r in results) / max(1, n_frames),
                "per_trajectory_scene_error_m": [None if not np.isfinite(x) else float(x) for x in per_traj],
            }  # fmt: skip
        scene_trace = {m: np.nanmean(np.stack([r["scene_error_m"][m] for r in results]), axis=0) for m in names}
    first = results[0]
    return {
        "config": config,
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    "processor": platform.processor() or platform.machine()},
        "wall_s": wall_s,
        "keypoint_names": first["keypoint_names"],
        "seeds": [r["seed"] for r in results],
        "methods": out_methods,
        "traces": {
            "scene_error_m": {m: _nan_list(v) for m, v in scene_trace.items()},
            "seed": first["seed"],
            "keypoint_gt_m": [_nan_list(row) for row in first["keypoint_gt_m"]],
            "keypoint_pred_m": {m: [_nan_list(row) for row in first["keypoint_pred_m"][m]] for m in names},
        },
        "correlation": first["correlation"],
    }  # fmt: skip


def _nan_list(x: np.ndarray) -> list[float | None]:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(x, dtype=np.float64).ravel()]
