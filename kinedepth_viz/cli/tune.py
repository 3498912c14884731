"""``kinedepth-viz tune``: Σ0, Σt, Σo of a Kalman method chosen by an Optuna study over recordings."""

from __future__ import annotations

import argparse
import sys

from .common import (
    TUNE_METHODS,
    Subcommand,
    add_force,
    add_no_progress,
    add_workers,
    check_counts,
    command_line,
    pool_workers,
)


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``tune``."""
    from ..tune.objective import OBJECTIVES, tunable_methods
    from ..tune.study import RANGES

    ranges = ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in RANGES.items())
    p.add_argument("--data", nargs="+", required=True, metavar="DIR", help="recording folders, scored in this order")
    p.add_argument(
        "--method", type=TUNE_METHODS, required=True, help=f"the preset tuned: {', '.join(tunable_methods())}"
    )
    p.add_argument(
        "--trials", type=int, required=True, help="finished trials wanted in the study, earlier runs included"
    )
    p.add_argument(
        "--objective",
        choices=OBJECTIVES,
        default="heldout",
        help="heldout: leave-one-keypoint-out error against the kinematic depth (no ground truth); nis: "
        "|mean(NIS/n) - 1|; gt: the GT scene error (simulator recordings). docs/tuning.md (default heldout)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the TPE sampler (default 0)")
    p.add_argument("--frames", type=int, default=None, help="use only the first N frames of each recording")
    p.add_argument(
        "--storage",
        default=None,
        metavar="FILE|URL",
        help="the study: a journal file (default JSON.journal beside --json) or a database URL "
        "(sqlite:///f.db); a killed run resumes from it, a rerun with more --trials continues it",
    )
    p.add_argument("--json", required=True, help=f"every trial and the best setting (log-uniform ranges: {ranges})")
    p.add_argument(
        "--best-config",
        required=True,
        metavar="FILE.toml",
        help="the best setting as a method file that serve/eval/benchmark --config load",
    )
    add_workers(p, help="trials scored at once (default 1)")
    add_force(p, what="--json and --best-config")
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    """Runs ``tune``."""
    from ..eval.parallel import open_pool
    from ..eval.recording_eval import write_json
    from ..io.outputs import check_output, check_outputs, write_atomic
    from ..tune.data import load_recording
    from ..tune.method_file import method_file_text
    from ..tune.study import optuna_module, run_study

    check_counts(args, "trials", "frames", "workers")
    args.workers = pool_workers(args)
    optuna_module()  # the missing extra, before any recording is read
    inputs = {f"--data {d}": d for d in args.data}
    check_outputs([("--json", args.json), ("--best-config", args.best_config)], inputs=inputs, force=args.force)
    storage = args.storage or f"{args.json}.journal"
    if "://" not in storage:  # a journal file: never inside a recording; an existing one is the study resumed
        check_output(storage, flag="--storage", inputs=inputs, force=True)
    recs = [load_recording(d, max_frames=args.frames) for d in args.data]
    with open_pool(args.executor, workers=args.workers) as pool:
        res = run_study(
            recs,
            args.method,
            trials=args.trials,
            objective=args.objective,
            seed=args.seed,
            storage=storage,
            pool=pool,
            progress=not args.no_progress,
        )
    write_json({"produced_by": command_line(args), **res.to_json()}, args.json)
    b = res.best
    comments = (
        f"written by {command_line(args)}",
        f"objective {res.objective}: {b['value']:.6g} (trial {b['trial']} of {len(res.trials)}, "
        f"{len(res.recordings)} recordings)",
    )
    options = {k: b[k] for k in ("sigma0", "sigma_t", "sigma_o")}
    write_atomic(args.best_config, method_file_text(f"{args.method}_tuned", args.method, options, comments=comments))
    print(
        f"best of {len(res.trials)} trials: sigma0={b['sigma0']:.3g} sigma_t={b['sigma_t']:.3g} "
        f"sigma_o={b['sigma_o']:.3g}, {res.objective} {b['value']:.4g}; wrote {args.json} and {args.best_config}",
        file=sys.stderr,
    )
    return 0


COMMAND = Subcommand("Σ0, Σt, Σo of a Kalman method by an Optuna study (no ground truth needed)", add_args, run)
