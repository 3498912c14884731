"""``kinedepth-viz pick-place``: closed-loop marker pick-and-place in simulation (paper Table II)."""

from __future__ import annotations

import argparse
import sys

from .common import (
    PICK_METHODS,
    Subcommand,
    add_force,
    add_method,
    add_no_progress,
    add_workers,
    check_counts,
    pool_workers,
)
from .mde_flags import add_mde_profile, mde_choice

METHOD_HELP = (
    "estimators, benchmark presets and/or 'oracle' (default: kf lstm hybrid lstm_joint hybrid_memory affine "
    "kf_disparity_anchored oracle, in the paper's loop); kf_disparity_anchored_goal, kf_disparity_anchored_goal_rel "
    "and kf_goal_rel (beyond the paper) weight each keypoint in the β update by its closeness to the goal pixel's "
    "ray; a suffix makes an ablation that uses the known table: "
    "+table (grasp aligned in pixels, height from the known table), +tablecup (the same for "
    "placing over the cup), +image, +imagecup (depth difference from the regressor)"
)
"""Help of pick-place's ``--method``."""


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``pick-place``."""
    p.add_argument(
        "--trials",
        type=int,
        default=25,
        help="placements per method (default 25, configs cycle easy/intermediate/hard)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the placements and the simulated MDE (default 0)")
    add_method(p, PICK_METHODS, many=True, help=METHOD_HELP)
    add_workers(p, help="worker processes (spawn, 1 torch thread each)")
    add_mde_profile(p, what="the task's simulated camera (default: the calibrated profile)")
    p.add_argument("--json", required=True, help="output JSON file")
    add_force(p, what="--json")
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    """Runs ``pick-place``."""
    from ..eval.recording_eval import write_json
    from ..io.outputs import check_output
    from ..pickplace.config import DEFAULT_METHODS
    from ..pickplace.run import run_pick_place

    check_counts(args, "trials", "workers")
    args.workers = pool_workers(args)
    check_output(args.json, flag="--json", force=args.force)
    profile, overrides = mde_choice(args)
    res = run_pick_place(
        trials=args.trials,
        seed=args.seed,
        methods=args.method or DEFAULT_METHODS,
        workers=args.workers,
        executor=args.executor,
        progress=not args.no_progress,
        mde_profile=profile,
        mde_overrides=overrides,
    )
    write_json(res.to_json(), args.json)
    for name, m in res.methods.items():
        print(f"{name:>8}: success {m.success_rate:.0%} {m.by_config}", file=sys.stderr)
    return 0


COMMAND = Subcommand("closed-loop marker pick-and-place in simulation (paper Table II)", add_args, run)
