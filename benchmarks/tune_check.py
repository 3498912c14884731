"""Does tuning without ground truth work? The experiment of docs/tuning.md "Does it work".

For each method: an Optuna study (``tune.study.run_study``, the code of ``kinedepth-viz tune``) on
simulated tuning trajectories with the held-out objective (no ground truth used), a second study on
the same trajectories with the GT scene error, then Table I's scene error (``eval.benchmark.run_benchmark``)
on other trajectories for the paper's default setting, the held-out-tuned and the GT-tuned one. Prints
one JSON object and the markdown table of docs/tuning.md.

    .venv/bin/python benchmarks/tune_check.py [--methods kf kf_disparity] [--tune-seeds 110 ...]
        [--test-seeds 0 ...] [--frames 60] [--trials 40] [--workers 1]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from kinedepth_viz.eval.benchmark import run_benchmark
from kinedepth_viz.presets import METHODS
from kinedepth_viz.robot.model import default_robot
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.scenario import default_scenario, with_overrides
from kinedepth_viz.tune.data import observe_frames
from kinedepth_viz.tune.objective import make_tuned
from kinedepth_viz.tune.study import run_study


def _recordings(seeds: list[int], frames: int) -> list:
    out = []
    for s in seeds:
        sc = with_overrides(default_scenario(), frames=frames, seed=s)
        sim = Simulation(sc, robot=default_robot(sc.robot.mesh_kind))
        out.append(observe_frames(sim, sim.robot, sim.keypoint_spec, name=f"seed {s}"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", nargs="+", default=["kf", "kf_disparity"])
    ap.add_argument("--tune-seeds", type=int, nargs="+", default=[110, 111, 112, 113, 114])
    ap.add_argument("--test-seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0, help="the samplers' seed")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    t0 = time.perf_counter()
    recs = _recordings(args.tune_seeds, args.frames)
    t_obs = time.perf_counter() - t0
    extra, tuned = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for m in args.methods:
            for objective in ("heldout", "gt"):
                res = run_study(
                    recs,
                    m,
                    trials=args.trials,
                    objective=objective,
                    seed=args.seed,
                    storage=Path(tmp) / f"{m}-{objective}",
                )
                b = res.best
                name = f"{m}_tuned_{objective}"
                params = {k: b[k] for k in ("sigma0", "sigma_t", "sigma_o")}
                extra[name] = make_tuned(METHODS[m], params)
                tuned[name] = {**params, "tune_value": b["value"], "wall_s": round(res.wall_s, 1)}
    t_tune = time.perf_counter() - t0 - t_obs
    names = [n for m in args.methods for n in (m, f"{m}_tuned_heldout", f"{m}_tuned_gt")]
    seeds = sorted(args.test_seeds)
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise SystemExit("--test-seeds must be consecutive (run_benchmark's seeds S..S+N-1)")
    bench = run_benchmark(
        names, trajectories=len(seeds), seed=seeds[0], frames=args.frames, workers=args.workers, extra_methods=extra
    )
    scene = {n: (bench.methods[n].scene_error_m, bench.methods[n].scene_error_std_m) for n in names}
    rows = []
    for m in args.methods:
        d, h, g = scene[m][0], scene[f"{m}_tuned_heldout"][0], scene[f"{m}_tuned_gt"][0]
        rows.append(
            {
                "method": m,
                "default_m": d,
                "heldout_m": h,
                "gt_m": g,
                "heldout_vs_default": h / d,
                "heldout_vs_gt": h / g,
            }
        )
    out = {
        "tune_seeds": args.tune_seeds,
        "test_seeds": seeds,
        "frames": args.frames,
        "trials": args.trials,
        "tuned": tuned,
        "scene_error_m": {n: {"mean": v[0], "std": v[1]} for n, v in scene.items()},
        "rows": rows,
        "wall_s": {"observe": round(t_obs, 1), "tune": round(t_tune, 1), "score": round(bench.wall_s, 1)},
    }
    print(json.dumps(out, indent=2))
    print()
    print(
        "| method | paper default (cm) | tuned, held-out (cm) | tuned, GT (cm) | held-out / default | held-out / GT |"
    )
    print("|---|---|---|---|---|---|")
    for r, m in zip(rows, args.methods):
        sd = scene[m][1], scene[f"{m}_tuned_heldout"][1], scene[f"{m}_tuned_gt"][1]
        print(
            f"| {m} | {100 * r['default_m']:.2f} ± {100 * sd[0]:.2f} | {100 * r['heldout_m']:.2f} ± {100 * sd[1]:.2f} "
            f"| {100 * r['gt_m']:.2f} ± {100 * sd[2]:.2f} | {r['heldout_vs_default']:.2f} | {r['heldout_vs_gt']:.2f} |"
        )
    print()
    print("| setting | Σ0 | Σt | Σo |")
    print("|---|---|---|---|")
    for n, t in tuned.items():
        print(f"| {n} | {t['sigma0']:.3g} | {t['sigma_t']:.3g} | {t['sigma_o']:.3g} |")


if __name__ == "__main__":
    main()
