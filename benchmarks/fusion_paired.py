"""Paired per-trajectory comparisons of a benchmark.json (``kinedepth-viz benchmark --out DIR``): for each
``*_fused`` method, its scene error against its un-fused preset, ``oracle_poly2``, ``oracle_affine`` and
``affine`` on the same trajectories: mean of the per-trajectory ratio and of the difference (cm), each with
Student's t 95 % interval (``eval.intervals.t_mean_interval``), and on how many trajectories it is lower.

    .venv/bin/python benchmarks/fusion_paired.py docs/checks/fusion_tableI/benchmark.json > docs/checks/fusion_tableI_paired.json
"""

from __future__ import annotations

import json
import sys

import numpy as np

from kinedepth_viz.eval.intervals import t_mean_interval


def main(path: str) -> None:
    d = json.load(open(path))
    cm = {m: np.array(v["per_trajectory_scene_error_m"], dtype=float) * 100 for m, v in d["methods"].items()}
    out: dict = {
        "source": path,
        "seeds": d["seeds"],
        "mde_overrides": d["config"].get("mde_overrides"),
        "scene_cm": {m: round(float(v.mean()), 4) for m, v in cm.items()},
        "paired": {},
    }
    for m in [m for m in cm if m.endswith("_fused")]:
        for ref in (m[: -len("_fused")], "oracle_poly2", "oracle_affine", "affine"):
            if ref not in cm:
                continue
            ratio, diff = cm[m] / cm[ref], cm[m] - cm[ref]
            out["paired"][f"{m} vs {ref}"] = {
                "mean_ratio": round(float(ratio.mean()), 4),
                "ratio_t95": [round(float(x), 4) for x in t_mean_interval(ratio)],
                "mean_diff_cm": round(float(diff.mean()), 4),
                "diff_t95_cm": [round(float(x), 4) for x in t_mean_interval(diff)],
                "lower_on": f"{int((diff < 0).sum())} of {diff.size}",
            }
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main(sys.argv[1])
