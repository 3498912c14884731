"""``kinedepth-viz benchmark``: Table I over many simulated trajectories (markdown, JSON, PNG figures)."""

from __future__ import annotations

import argparse
import sys

from .common import (
    BENCHMARK_METHODS,
    Subcommand,
    add_config,
    add_force,
    add_method,
    add_no_progress,
    add_workers,
    check_counts,
    command_line,
    config_method,
    pool_workers,
)
from .mde_flags import add_mde_profile, mde_choice


def _event_name(value: str) -> str:
    """argparse ``type`` of ``--event``: a name of ``sim.events.EVENTS``."""
    from ..sim.events import check_events

    try:
        return check_events([value])[0]
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``benchmark``."""
    p.add_argument("--trajectories", type=int, default=25, help="random trajectories, seeds S..S+N-1 (default 25)")
    p.add_argument("--frames", type=int, default=90, help="frames per trajectory (default 90)")
    p.add_argument("--seed", type=int, default=0, help="first seed S (default 0)")
    p.add_argument("--width", type=int, default=320, help="image width (default 320)")
    p.add_argument("--height", type=int, default=240, help="image height (default 240)")
    add_method(
        p, BENCHMARK_METHODS, many=True, help="method presets (default: all, none with --config; oracles always)"
    )
    add_config(p, use="run beside the --method ones (tune --best-config writes one)")
    add_workers(p, help="worker processes, one trajectory each (default 1)")
    add_mde_profile(p, what="every trajectory (default: the default scenario's, calibrated)")
    p.add_argument(
        "--event",
        type=_event_name,
        action="append",
        default=[],
        metavar="NAME",
        help="a scene event in every trajectory, repeatable: camera_bump, object_moved, person "
        "(sim/events.py, docs/simulator.md 'Scene events'; default: none)",
    )
    p.add_argument("--out", required=True, help="folder for benchmark.json, benchmark.md and the PNG figures")
    p.add_argument("--markdown", default=None, help="write the markdown page here instead of OUT/benchmark.md")
    add_force(p, what="the files of --out and --markdown")
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    """Runs ``benchmark``."""
    from ..eval.benchmark import run_benchmark
    from ..eval.report import best_method, report_paths, write_report
    from ..io.outputs import check_output, check_outputs

    check_counts(args, "trajectories", "frames", "width", "height", "workers")
    args.workers = pool_workers(args)
    profile, overrides = mde_choice(args)
    loaded = config_method(args)
    methods = args.method
    if loaded:
        methods = [*(args.method or []), loaded[0]]
    check_output(args.out, flag="--out", kind="folder")
    files = report_paths(args.out, args.markdown).items()
    check_outputs(
        [("--markdown" if k == "markdown" and args.markdown else "--out", p) for k, p in files], force=args.force
    )
    res = run_benchmark(
        methods,
        trajectories=args.trajectories,
        seed=args.seed,
        frames=args.frames,
        width=args.width,
        height=args.height,
        workers=args.workers,
        executor=args.executor,
        progress=not args.no_progress,
        mde_profile=profile,
        mde_overrides=overrides,
        events=args.event,
        extra_methods=dict([loaded]) if loaded else None,
    )
    paths = write_report(res, args.out, markdown=args.markdown, command=command_line(args))
    for name, m in res.methods.items():
        print(f"{name:>22}: scene error {100 * (m.scene_error_m or float('nan')):.1f} cm", file=sys.stderr)
    print(f"best: {best_method(res)}; {res.wall_s:.0f} s; wrote {paths['markdown']} and {args.out}", file=sys.stderr)
    return 0


COMMAND = Subcommand("Table I over many simulated trajectories: markdown, JSON, PNG figures", add_args, run)
