"""Paired comparison of two ``anchoring_events.py`` outputs on the same seeds (e.g. base code vs a branch).

For each bump event, method and window: the per-seed ratio (event run / same seed without the event) of
both outputs, their difference (B - A) per seed, its mean with Student's t 95 % interval
(``eval.intervals.t_mean_interval``), the number of seeds where B is lower, and each side's mean with its
own t interval. Several outputs per side (``--a f1 f2 --b g1 g2``) are concatenated in order: the seeds
must match pairwise. Printed as one JSON object.

    .venv/bin/python benchmarks/anchoring_events_paired.py --a BASE.json ... --b BRANCH.json ... [--methods NAME ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from kinedepth_viz.eval.intervals import t_mean_interval


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--a", nargs="+", required=True, help="outputs of the first code (e.g. base)")
    parser.add_argument("--b", nargs="+", required=True, help="outputs of the second code, same seeds")
    parser.add_argument("--methods", nargs="+", help="methods compared (default: every method of both)")
    args = parser.parse_args()
    sides = {k: [json.load(open(p)) for p in getattr(args, k)] for k in ("a", "b")}
    seeds = {k: [s for d in v for s in d["seeds"]] for k, v in sides.items()}
    if seeds["a"] != seeds["b"]:
        raise SystemExit(f"the seeds differ: {seeds['a']} vs {seeds['b']}")
    methods = args.methods or [m for m in sides["a"][0]["methods"] if m in sides["b"][0]["methods"]]
    out: dict = {"a": args.a, "b": args.b, "seeds": seeds["a"], "paired": {}}
    for event in sides["a"][0]["ratio_stats"]:
        for m in methods:
            for w in sides["a"][0]["ratio_stats"][event][m]:
                per = {
                    k: np.concatenate([d["ratio_stats"][event][m][w]["per_seed"] for d in v]) for k, v in sides.items()
                }
                diff = per["b"] - per["a"]
                out["paired"].setdefault(event, {}).setdefault(m, {})[w] = {
                    "a_mean_ci95_t": [
                        round(float(per["a"].mean()), 4),
                        *map(lambda x: round(x, 4), t_mean_interval(per["a"])),
                    ],
                    "b_mean_ci95_t": [
                        round(float(per["b"].mean()), 4),
                        *map(lambda x: round(x, 4), t_mean_interval(per["b"])),
                    ],
                    "b_minus_a_per_seed": [round(float(x), 4) for x in diff],
                    "b_minus_a_mean": round(float(diff.mean()), 4),
                    "b_minus_a_ci95_t": [round(x, 4) for x in t_mean_interval(diff)],
                    "b_lower_on": f"{int((diff < 0).sum())} of {diff.size}",
                }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
