"""How far the regressor's depth at the pick-place marker is from the truth, and how far any β could bring it;
prints JSON (docs/pickplace.md, v7: why no estimator reaches the grasp window).

One closed-loop trial of ``--method`` is run as ``pick-place`` runs it. In every frame that shows the marker,
at its pixels' median relative depth r:

- ``beta_mm``: f(r, β_t) - Z_true, the estimator's error at the marker (the goal's depth error);
- ``global_oracle_mm``: the same with β fitted by least squares to the ground truth of *every* pixel of that
  frame (the best one global regressor can do);
- ``local_oracle_mm``: β fitted to the ground truth of an 80 px window around the marker, the marker's own
  pixels excluded (the best a fit weighted towards the goal could do).

Z_true is the median ground-truth depth of the marker's pixels.

Usage: ``.venv/bin/python benchmarks/pickplace_marker_depth.py [--method kf] [--trial 0] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from kinedepth_viz.eval.metrics import oracle_beta
from kinedepth_viz.pickplace.config import TaskConfig
from kinedepth_viz.pickplace.episode import Episode
from kinedepth_viz.pickplace.run import trial_placements

WINDOW_PX = 40
"""Half side of the local fit's window."""


class _Traced(Episode):
    """An episode that records the marker's depth errors after every frame."""

    rows: list[dict[str, float]]

    def _frame(self) -> None:
        super()._frame()
        marker = self.seg == self.marker_id
        if marker.sum() < 3 or self.estimator is None:
            return
        v, u = np.nonzero(marker)
        z_true = float(np.median(self.depth_gt[v, u]))
        r = np.array([np.median(self.rel[v, u])])
        finite = np.isfinite(self.depth_gt) & np.isfinite(self.rel)
        window = np.zeros_like(finite)
        cu, cv = int(u.mean()), int(v.mean())
        window[max(cv - WINDOW_PX, 0) : cv + WINDOW_PX, max(cu - WINDOW_PX, 0) : cu + WINDOW_PX] = True
        fam, reg = self.regressor.name, self.regressor

        def err_mm(beta: np.ndarray) -> float:
            return round(1000 * (float(reg.apply(r, beta)[0]) - z_true), 1)

        self.rows.append(
            {
                "step": self.steps,
                "marker_px": int(marker.sum()),
                "z_true_m": round(z_true, 4),
                "beta_mm": err_mm(self.beta),
                "global_oracle_mm": err_mm(oracle_beta(self.rel, self.depth_gt, finite, fam)),
                "local_oracle_mm": err_mm(oracle_beta(self.rel, self.depth_gt, finite & window & ~marker, fam)),
            }
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="kf", help="an estimator preset (not the oracle)")
    ap.add_argument("--trial", type=int, default=0, help="trial index of the pick-place run")
    ap.add_argument("--seed", type=int, default=0, help="seed of the placements (as pick-place --seed)")
    args = ap.parse_args()
    placement, mde_seed = trial_placements(args.trial + 1, args.seed)[args.trial]
    ep = _Traced(args.method, placement, mde_seed, TaskConfig())
    ep.rows = []
    res = ep.run()
    keys = ("beta_mm", "global_oracle_mm", "local_oracle_mm")
    summary = {k: [min(r[k] for r in ep.rows), max(r[k] for r in ep.rows)] for k in keys} if ep.rows else {}
    out = {
        "method": args.method,
        "trial": args.trial,
        "seed": args.seed,
        "config": placement.config,
        "outcome": res["reason"],
        "frames_with_marker": len(ep.rows),
        "range_mm": summary,
        "frames": ep.rows,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
