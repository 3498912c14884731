"""Diagnostic on the tuning seeds 100..105 only: is the gap of the anchored plane presets to oracle_poly2 the
regressor family? A poly2 KF (kf_slow's Σt = 1e-5 I; Σo the paper's 0.03 or kf_surface's 0.03*16) on
keypoints + plane pixels, anchored. Not a preset; nothing here is chosen on Table I seeds.

    .venv/bin/python benchmarks/anchored_plane_poly2.py > docs/checks/anchored_plane_poly2_tuning.json
"""

from __future__ import annotations

import json
import time

import numpy as np

from kinedepth_viz.eval.benchmark import run_trajectory
from kinedepth_viz.eval.parallel import map_tasks
from kinedepth_viz.presets import MethodSpec

EXTRA = {
    "kf_poly2_kp_plane_anchored_so003": MethodSpec(
        "kf", (("sigma_t", 1e-5),), observation="keypoints+plane", anchored=True
    ),
    "kf_poly2_kp_plane_anchored_so048": MethodSpec(
        "kf", (("sigma_t", 1e-5), ("sigma_o", 0.03 * 16)), observation="keypoints+plane", anchored=True
    ),
    "kf_poly2_kp_plane_so048": MethodSpec(
        "kf", (("sigma_t", 1e-5), ("sigma_o", 0.03 * 16)), observation="keypoints+plane"
    ),
}
METHODS = ["affine", "kf_disparity_kp_plane", "kf_disparity_kp_plane_anchored", *EXTRA]


def task(seed):
    tr = run_trajectory(seed, METHODS, frames=90, extra_methods=EXTRA)
    return {m: float(np.nanmean(t.scene_error_m)) for m, t in tr.scores.methods.items()}


if __name__ == "__main__":
    t0 = time.perf_counter()
    seeds = list(range(100, 106))
    res = list(map_tasks(task, seeds, workers=2, progress=False))
    out = {"seeds": seeds, "frames": 90, "wall_s": round(time.perf_counter() - t0, 1), "scene_cm": {}}
    for m in res[0]:
        v = np.array([r[m] for r in res]) * 100
        out["scene_cm"][m] = [
            round(float(v.mean()), 3),
            round(float(v.std(ddof=1)), 3),
            [round(float(x), 3) for x in v],
        ]
    print(json.dumps(out, indent=1))
