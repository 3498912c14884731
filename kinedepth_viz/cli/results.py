"""``kinedepth-viz results``: docs/results.md with Table I, the curve-fit table and Table II in one run."""

from __future__ import annotations

import argparse
import sys

from .common import (
    PICK_METHODS,
    Subcommand,
    add_method,
    add_no_progress,
    add_workers,
    check_counts,
    command_line,
)


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``results``."""
    from ..results import PARTS, RESULTS_PICKPLACE_METHODS

    p.add_argument("--markdown", default="docs/results.md", help="the results page (default docs/results.md)")
    p.add_argument("--figures", default="docs/results",
                   help="folder of the figures and of each part's JSON (default docs/results)")
    p.add_argument("--trajectories", type=int, default=25, help="Table I: random trajectories (default 25)")
    p.add_argument("--frames", type=int, default=90, help="Table I: frames per trajectory (default 90)")
    p.add_argument("--trials", type=int, default=25, help="Table II: placements per method (default 25)")
    p.add_argument("--seed", type=int, default=0, help="first trajectory seed and pick-place seed (default 0)")
    add_workers(p, help="worker processes for Table I and II (default 1)")
    p.add_argument("--fit-data", default="demo_data/panda_random",
                   help="recording of the curve-fit table (default demo_data/panda_random)")
    p.add_argument("--fit-frames", type=int, default=60, help="curve-fit table: first N frames (default 60)")
    add_method(p, PICK_METHODS, many=True, flag="--pick-method",
               help=f"Table II's methods (default: {' '.join(RESULTS_PICKPLACE_METHODS)})")
    p.add_argument("--reuse", nargs="+", default=[], choices=PARTS,
                   help="re-render these parts from their saved JSON instead of running them")
    add_no_progress(p, help="no progress bars")


def run(args: argparse.Namespace) -> int:
    """Runs ``results``."""
    from ..results import RESULTS_PICKPLACE_METHODS, run_results

    check_counts(args, "trajectories", "frames", "trials", "workers", "fit_frames")
    out = run_results(args.markdown, args.figures, trajectories=args.trajectories, frames=args.frames,
                      trials=args.trials, seed=args.seed, workers=args.workers, fit_data=args.fit_data,
                      fit_frames=args.fit_frames, pickplace_methods=args.pick_method or RESULTS_PICKPLACE_METHODS,
                      reuse=args.reuse, progress=not args.no_progress, command=command_line(args))
    print(f"wrote {out['markdown']} (figures and JSON in {out['figures']})", file=sys.stderr)
    return 0


COMMAND = Subcommand("docs/results.md: Table I, the curve-fit table and Table II in one run", add_args, run)
