"""Tuning record of the keypoints-only disparity-KF presets on seeds disjoint from Table I's.

Runs variants of ``kf_disparity_gated`` (Σt, the relative noise σ_rel², the gate, the jump test, the
common scale walk) and of the anchored disparity KF (``kf_disparity_anchored``: Σt, noise model) on tuning seeds (default 100..105, 90 frames; Table I uses 0..24) and prints one JSON
object: per variant the scene error (mean ± std over trajectories of each trajectory's mean over its
frames, cm, as Table I), the mean keypoint error, and the ratio to the per-frame poly2 oracle on the
same trajectories. The variants are registered as extra presets in this process (and in its
``spawn`` workers, which import this file), never in the package.

    .venv/bin/python benchmarks/tune_disparity_kf.py [--seeds 100 101 ...] [--frames 90] [--workers 2]
        [--mde segment_scale_std=0 detail_std=0] [--only-preset | --variants REGEX]

``--mde`` changes the depth model (``eval.mde_variants``) to see which of its errors limits the
keypoint filters; ``--only-preset`` skips the grid, ``--variants REGEX`` runs part of it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import time

import numpy as np

from kinedepth_viz.eval.benchmark import run_trajectory
from kinedepth_viz.eval.parallel import map_tasks
from kinedepth_viz.presets import METHODS, MethodSpec

BASE = dict(METHODS["kf_disparity_gated"].options)


def _variants() -> dict[str, tuple[dict, str, bool]]:
    """Variant name -> (kf_disparity options, observation source, anchored)."""
    out = {}
    for st, rel, walk in itertools.product((1e-6, 1e-5, 1e-4), (5e-4, 1e-3, 2e-3), (0.0, 1e-4, 1e-3)):
        opts = {**BASE, "sigma_t": st, "sigma_rel": rel, "scale_walk": walk}
        out[f"st{st:g}_rel{rel:g}_walk{walk:g}"] = (opts, "keypoints", False)
    out["gated_no_gate"] = ({**BASE, "gate": None}, "keypoints", False)
    out["gated_no_jump"] = ({**BASE, "jump_gate": None}, "keypoints", False)
    out["gated_huber2"] = ({**BASE, "gate": None, "huber": 2.0}, "keypoints", False)
    # static-scene anchoring (core.anchoring): the keypoints of the whole history in one regression
    for st in (1e-7, 1e-6, 3e-6, 1e-5, 3e-5):
        out[f"anchored_st{st:g}_depth"] = ({"sigma_t": st}, "keypoints", True)
        out[f"anchored_st{st:g}_rel1e-3"] = (
            {"sigma_t": st, "noise_model": "relative", "sigma_rel": 1e-3},
            "keypoints",
            True,
        )
    out["anchored_gated"] = (BASE, "keypoints", True)
    # anchoring on the keypoints plus the support plane (assumes the known table plane, like *_plane)
    plane = dict(METHODS["kf_disparity_kp_plane"].options)
    out["kp_plane_anchored"] = (plane, "keypoints+plane", True)
    for st in (1e-7, 1e-6):
        out[f"kp_plane_anchored_st{st:g}"] = ({**plane, "sigma_t": st}, "keypoints+plane", True)
    return out


VARIANTS = _variants()
for _name, (_opts, _obs, _anchored) in VARIANTS.items():  # registered at import, so spawn workers see them too
    METHODS[f"tune:{_name}"] = MethodSpec(
        "kf_disparity", tuple(_opts.items()), observation=_obs, anchored=_anchored, description=_name
    )


def _task(args: tuple[int, int, dict[str, float], str | None]) -> dict[str, list]:
    seed, frames, mde, pattern = args
    names = ["kf_disparity_gated", "kf_disparity_anchored", "kf_disparity_kp_plane", "affine"]
    names += [f"tune:{v}" for v in VARIANTS if pattern is not None and re.search(pattern, v)]
    tr = run_trajectory(seed, names, frames=frames, mde_overrides=mde or None)
    return {
        m: [float(np.nanmean(t.scene_error_m)), float(np.nanmean(t.keypoint_error_m))]
        for m, t in tr.scores.methods.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(100, 106)))
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--mde",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="depth-model overrides of the calibrated profile (e.g. segment_scale_std=0), to see what limits",
    )
    parser.add_argument(
        "--only-preset",
        action="store_true",
        help="run only the presets kf_disparity_gated, kf_disparity_anchored, kf_disparity_kp_plane, affine and the oracles",
    )
    parser.add_argument("--variants", default="", metavar="REGEX", help="run only the grid variants matching REGEX")
    args = parser.parse_args()
    mde = {k: float(v) for k, v in (kv.split("=", 1) for kv in args.mde)}
    t0 = time.perf_counter()
    per_seed = map_tasks(
        _task,
        [(s, args.frames, mde, None if args.only_preset else args.variants) for s in args.seeds],
        workers=args.workers,
        progress=True,
    )
    names = list(per_seed[0])
    scene = {m: np.array([r[m][0] for r in per_seed]) * 100 for m in names}
    kp = {m: np.array([r[m][1] for r in per_seed]) * 100 for m in names}
    oracle = scene["oracle_poly2"]
    rows = sorted(
        (
            {
                "method": m,
                "scene_cm": round(float(scene[m].mean()), 3),
                "scene_std_cm": round(float(scene[m].std(ddof=1)), 3) if len(args.seeds) > 1 else None,
                "keypoint_cm": round(float(kp[m].mean()), 3),
                "ratio_to_oracle_poly2": round(float(scene[m].mean() / oracle.mean()), 3),
                "options": dict(METHODS[m].options) if m in METHODS else None,
                "observation": (METHODS[m].observation + ("+anchored" if METHODS[m].anchored else ""))
                if m in METHODS
                else "oracle",
            }
            for m in names
        ),
        key=lambda r: r["scene_cm"],
    )
    print(
        json.dumps(
            {
                "benchmark": "tune_disparity_kf",
                "seeds": args.seeds,
                "frames": args.frames,
                "mde_overrides": mde,
                "cpu_count": os.cpu_count(),
                "wall_s": round(time.perf_counter() - t0, 1),
                "results": rows,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
