"""Wall time of the benchmark on each executor, 1 and 2 workers, and whether their JSON is identical.

Runs ``eval.benchmark.run_benchmark`` four times on the same seeds: the default executor (this process;
a 2-process spawn pool) and a Dask ``LocalCluster`` of 1 and 2 workers (its start-up included, as a
user of ``--executor dask`` pays it). Prints one JSON object: per run the wall time, and whether its
JSON equals the first run's once what measures the run (wall time, ms/frame, machine, workers) is
removed.

    .venv/bin/python benchmarks/executor.py [--trajectories 4] [--frames 30] [--method kf lstm ...]
"""

from __future__ import annotations

import argparse
import json
import os
import time

from kinedepth_viz.eval.benchmark import run_benchmark


def _stable(d: dict) -> dict:
    d = {k: v for k, v in d.items() if k not in ("wall_s", "machine")}
    d["config"] = {k: v for k, v in d["config"].items() if k != "workers"}
    d["methods"] = {m: {k: v for k, v in row.items() if k != "ms_per_frame"} for m, row in d["methods"].items()}
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=4)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--method", nargs="+", default=["kf", "kf_disparity", "lstm", "lsq"])
    args = ap.parse_args()
    kw = dict(trajectories=args.trajectories, frames=args.frames, seed=args.seed)
    runs, first = {}, None
    for executor in ("process", "dask"):
        for workers in (1, 2):
            t0 = time.perf_counter()
            res = run_benchmark(args.method, workers=workers, executor=executor, **kw).to_json()
            wall = time.perf_counter() - t0
            stable = _stable(res)
            first = stable if first is None else first
            runs[f"{executor}_w{workers}"] = {"wall_s": round(wall, 2), "identical_to_process_w1": stable == first}
    out = {
        "trajectories": args.trajectories,
        "frames": args.frames,
        "methods": args.method,
        "cpus": os.cpu_count(),
        "runs": runs,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
