"""CPU seconds per pick-place trial, in one process, after the imports; prints JSON.

``pickplace_speed.py`` times a whole run: its CPU seconds include each process's start (about 6 CPU s of
imports per process, and the robot models loaded once per worker), which a 16-trial run does not amortise but
``make results``' 800 trials do. This runs the same trials as ``pick-place`` (``run_trial``, one torch thread,
as in a pool worker) one after the other in this process and reports ``time.process_time()`` per trial: the
first trial also pays what a worker loads once (robot models, the process caches of ``sim.scene`` and
``sim.render``), so ``cpu_s_after_first`` is the steady cost per trial of a long run. Run the code before and
after a change at the same time (the machine is shared) and compare the ratios.

Usage: ``PYTHONPATH=. .venv/bin/python benchmarks/pickplace_trial_cpu.py [--trials 2] [--method kf oracle ...]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main() -> None:
    import torch

    from kinedepth_viz.pickplace.config import DEFAULT_METHODS, TaskConfig
    from kinedepth_viz.pickplace.run import run_trial, trial_placements

    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--method", nargs="+", default=list(DEFAULT_METHODS))
    args = ap.parse_args()
    torch.set_num_threads(1)
    load0, t0 = os.getloadavg(), time.perf_counter()
    plan = trial_placements(args.trials, args.seed)
    per = []
    for m in args.method:
        for k, (placement, mde_seed) in enumerate(plan):
            c0 = time.process_time()
            run_trial(m, placement, mde_seed, TaskConfig(), trial=k)
            per.append({"method": m, "trial": k, "cpu_s": round(time.process_time() - c0, 2)})
    cpu = [p["cpu_s"] for p in per]
    out = {
        "load_avg_1min_before_after": [round(load0[0], 2), round(os.getloadavg()[0], 2)],
        "wall_s": round(time.perf_counter() - t0, 1),
        "trials": len(per),
        "cpu_s": round(sum(cpu), 1),
        "cpu_s_after_first": round(sum(cpu[1:]), 1),
        "cpu_s_per_trial_after_first": round(sum(cpu[1:]) / max(len(cpu) - 1, 1), 2),
        "per_trial": per,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
