"""Temporal fusion of the static pixels' anchored r' (core.fusion) on the TUNING seeds 100..105 only: the
anchored presets with and without it, one run, oracles included. Nothing here is chosen on Table I seeds.

    nice -n 10 .venv/bin/python benchmarks/fusion_tuning.py > docs/checks/fusion_tuning.json

Variants (options spelled out, so the script reproduces the JSON whatever the defaults): ``_fused`` = memory 50
frames, change test 4σ, erosion 1 cell (the default when this ran); ``_fused_n10`` memory 10 frames, erosion 1;
``_fused_e0`` memory 50, no erosion of the anchoring grid's static cells (chosen from this run: the default since,
and the ``*_fused`` presets).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import numpy as np

from kinedepth_viz.eval.benchmark import run_trajectory
from kinedepth_viz.eval.intervals import t_mean_interval
from kinedepth_viz.eval.parallel import map_tasks
from kinedepth_viz.presets import METHODS as PRESETS

BASE = ["kf_disparity_anchored", "kf_disparity_plane_anchored", "kf_disparity_kp_plane_anchored"]
E1 = (("frames", 50), ("erode_cells", 1))
EXTRA = {b + "_fused": dataclasses.replace(PRESETS[b], fusion=E1) for b in BASE}
EXTRA["kf_disparity_plane_anchored_fused_n10"] = dataclasses.replace(
    PRESETS["kf_disparity_plane_anchored"], fusion=(("frames", 10), ("erode_cells", 1))
)
EXTRA["kf_disparity_plane_anchored_fused_e0"] = dataclasses.replace(
    PRESETS["kf_disparity_plane_anchored"], fusion=(("frames", 50), ("erode_cells", 0))
)
METHODS = ["affine", *BASE, *EXTRA]
SEEDS = list(range(100, 106))


def task(seed: int) -> dict[str, float]:
    tr = run_trajectory(seed, METHODS, frames=90, extra_methods=EXTRA)
    return {m: float(np.nanmean(t.scene_error_m)) for m, t in tr.scores.methods.items()}


def main() -> None:
    t0 = time.perf_counter()
    res = list(map_tasks(task, SEEDS, workers=2, progress=False))
    names = list(res[0])
    cm = {m: np.array([r[m] for r in res]) * 100 for m in names}
    out: dict = {
        "command": "nice -n 10 .venv/bin/python benchmarks/fusion_tuning.py",
        "seeds": SEEDS,
        "frames": 90,
        "wall_s": round(time.perf_counter() - t0, 1),
        "scene_cm": {
            m: {"mean": round(float(v.mean()), 4), "per_seed": [round(float(x), 4) for x in v]} for m, v in cm.items()
        },
        "paired": {},
    }
    for m in names:
        for ref in ("oracle_poly2", "affine", *BASE):
            if m == ref or (ref in BASE and not m.startswith(ref + "_fused")):
                continue
            ratio = cm[m] / cm[ref]
            lo, hi = t_mean_interval(ratio)
            out["paired"][f"{m} / {ref}"] = {
                "mean_ratio": round(float(ratio.mean()), 4),
                "t95": [round(float(lo), 4), round(float(hi), 4)],
                "lower_on": int((cm[m] < cm[ref]).sum()),
            }
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
