"""Where a pick-place run's time goes, and what ``make results``' 100 trials x 8 methods would take; prints JSON
(docs/pickplace.md, v7 "Time"; issue 12's target: within 45 min on 2 cores through the worker pool).

Runs ``kinedepth-viz pick-place`` as the CLI does (``run_pick_place``) and reports the run's wall time, its CPU
time (this process and its pool workers: ``resource.getrusage``), the machine's load before and after, each
trial's seconds per stage summed over the run (render, depth model, keypoints, estimator, goals and state,
control, and the rest of the trial: scene set-up and the checks), and two projections to ``--project`` trials:

- ``projected_min_at_this_load``: trials x mean trial wall / workers (the other jobs on the machine as now);
- ``projected_min_2_free_cores``: trials x CPU seconds per trial / 2 (two cores for this run alone).

The 2 cores are shared with other jobs: compare before / after as ratios of runs made back to back.

Usage: ``.venv/bin/python benchmarks/pickplace_speed.py [--trials 2] [--workers 2] [--method kf oracle]
[--project 800]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

from kinedepth_viz.pickplace.config import DEFAULT_METHODS
from kinedepth_viz.pickplace.run import run_pick_place


def _cpu_s() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--method", nargs="+", default=list(DEFAULT_METHODS))
    ap.add_argument("--project", type=int, default=100 * len(DEFAULT_METHODS), help="trials to project to")
    args = ap.parse_args()
    load0, cpu0, t0 = os.getloadavg(), _cpu_s(), time.perf_counter()
    res = run_pick_place(trials=args.trials, seed=args.seed, methods=args.method, workers=args.workers, progress=False)
    wall, cpu, load1 = time.perf_counter() - t0, _cpu_s() - cpu0, os.getloadavg()
    trials = [t for row in res.methods.values() for t in row.per_trial]
    trial_wall = sum(t.wall_s for t in trials)
    stages: dict[str, float] = {}
    for t in trials:
        for k, v in (t.stage_s or {}).items():
            stages[k] = stages.get(k, 0.0) + v
    stages["rest_of_trial"] = trial_wall - sum(stages.values())
    n = len(trials)
    out = {
        "cpu_count": os.cpu_count(),
        "load_avg_1min_before_after": [round(load0[0], 2), round(load1[0], 2)],
        "workers": args.workers,
        "trials": n,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "mean_trial_wall_s": round(trial_wall / n, 2),
        "cpu_s_per_trial": round(cpu / n, 2),
        "stage_share": {k: round(v / trial_wall, 3) for k, v in stages.items()},
        "per_method_mean_trial_wall_s": {
            m: round(sum(t.wall_s for t in row.per_trial) / len(row.per_trial), 2) for m, row in res.methods.items()
        },
        "project_trials": args.project,
        "projected_min_at_this_load": round(args.project * trial_wall / n / args.workers / 60, 1),
        "projected_min_2_free_cores": round(args.project * cpu / n / 2 / 60, 1),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
