"""``kinedepth-viz results``: docs/results.md with Table I, the curve-fit table, Table II, both depth-model
profiles and the sensitivity study in one run."""

from __future__ import annotations

import argparse
import sys

from .common import (
    PICK_METHODS,
    CliError,
    Subcommand,
    add_force,
    add_method,
    add_no_progress,
    add_workers,
    check_counts,
    command_line,
    pool_workers,
)


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``results``."""
    from ..results import PARTS, RESULTS_PICKPLACE_METHODS

    p.add_argument("--markdown", default="docs/results.md", help="the results page (default docs/results.md)")
    p.add_argument(
        "--figures", default="docs/results", help="folder of the figures and of each part's JSON (default docs/results)"
    )
    p.add_argument("--trajectories", type=int, default=25, help="Table I: random trajectories (default 25)")
    p.add_argument("--frames", type=int, default=90, help="Table I: frames per trajectory (default 90)")
    p.add_argument(
        "--trials",
        type=int,
        default=100,
        help="Table II: placements per method (default 100: a 95 %% interval of about +-6..10 points)",
    )
    p.add_argument("--seed", type=int, default=0, help="first trajectory seed and pick-place seed (default 0)")
    add_workers(p, help="worker processes for Table I and II (default 1)")
    p.add_argument(
        "--fit-data",
        default="demo_data/panda_random",
        help="recording of the curve-fit table (default demo_data/panda_random)",
    )
    p.add_argument("--fit-frames", type=int, default=60, help="curve-fit table: first N frames (default 60)")
    add_method(
        p,
        PICK_METHODS,
        many=True,
        flag="--pick-method",
        help=f"Table II's methods (default: {' '.join(RESULTS_PICKPLACE_METHODS)})",
    )
    p.add_argument(
        "--harsh-trajectories",
        type=int,
        default=8,
        help="Table I with the harsh depth model (part benchmark_harsh): trajectories (default 8)",
    )
    p.add_argument("--harsh-frames", type=int, default=60, help="... and frames per trajectory (default 60)")
    p.add_argument(
        "--sens-trajectories",
        type=int,
        default=8,
        help="sensitivity study: trajectories per point, the same at every point (default 8)",
    )
    p.add_argument("--sens-frames", type=int, default=60, help="sensitivity study: frames per trajectory (default 60)")
    p.add_argument(
        "--sens-bias",
        type=float,
        nargs="+",
        default=[0.0, 0.03, 0.06, 0.09],
        metavar="AMP",
        help="sensitivity study: spatial-bias amplitudes bias_field_amp, the profile's added "
        "(default 0 0.03 0.06 0.09)",
    )
    p.add_argument(
        "--sens-flicker",
        type=float,
        nargs="+",
        default=[0.0, 1.0, 2.0, 4.0],
        metavar="K",
        help="sensitivity study: factors on the profile's flicker stds, 1 added (default 0 1 2 4)",
    )
    p.add_argument(
        "--parts",
        nargs="+",
        default=list(PARTS),
        choices=PARTS,
        help=f"the parts on the page (default: all, {' '.join(PARTS)})",
    )
    p.add_argument(
        "--reuse",
        nargs="+",
        default=[],
        choices=PARTS,
        help="re-render these parts from their saved JSON instead of running them",
    )
    add_force(p, what="the page, the figures and the parts' JSON")
    add_no_progress(p, help="no progress bars")


def _check_outputs(args: argparse.Namespace) -> None:
    """Every file ``results`` writes, checked before any part runs (``io.outputs``)."""
    from ..io.outputs import check_output, check_outputs
    from ..results import results_files

    written, reused = results_files(args.markdown, args.figures, parts=args.parts, reuse=args.reuse)
    fits = any(p in ("fit", "fit_harsh") and p not in args.reuse for p in args.parts)
    inputs = {"--fit-data": args.fit_data if fits else None} | {f"--reuse {p.stem}": p for p in reused}
    check_output(args.figures, flag="--figures", inputs=inputs, kind="folder")
    flags = {"markdown": "--markdown", "figure_dir": "--figures"}
    check_outputs([(flags[arg], path) for arg, path in written], inputs=inputs, force=args.force)


def run(args: argparse.Namespace) -> int:
    """Runs ``results``."""
    from ..eval.sensitivity import SensitivityConfig
    from ..results import RESULTS_PICKPLACE_METHODS, run_results

    check_counts(
        args,
        "trajectories",
        "frames",
        "trials",
        "workers",
        "fit_frames",
        "harsh_trajectories",
        "harsh_frames",
        "sens_trajectories",
        "sens_frames",
    )
    args.workers = pool_workers(args)
    for flag, values in (("--sens-bias", args.sens_bias), ("--sens-flicker", args.sens_flicker)):
        if any(not v >= 0 for v in values):
            raise CliError(f"{flag}: every value must be >= 0")
    _check_outputs(args)
    sens = SensitivityConfig(
        trajectories=args.sens_trajectories,
        frames=args.sens_frames,
        seed=args.seed,
        workers=args.workers,
        bias_amplitudes=tuple(args.sens_bias),
        flicker_factors=tuple(args.sens_flicker),
    )
    out = run_results(
        args.markdown,
        args.figures,
        trajectories=args.trajectories,
        frames=args.frames,
        trials=args.trials,
        seed=args.seed,
        workers=args.workers,
        executor=args.executor,
        fit_data=args.fit_data,
        fit_frames=args.fit_frames,
        pickplace_methods=args.pick_method or RESULTS_PICKPLACE_METHODS,
        reuse=args.reuse,
        progress=not args.no_progress,
        command=command_line(args),
        parts=args.parts,
        harsh_trajectories=args.harsh_trajectories,
        harsh_frames=args.harsh_frames,
        sensitivity=sens,
    )
    print(f"wrote {out['markdown']} (figures and JSON in {out['figures']})", file=sys.stderr)
    return 0


COMMAND = Subcommand("docs/results.md: Table I, the curve-fit table and Table II in one run", add_args, run)
