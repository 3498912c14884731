"""``kinedepth-viz fit-table``: fit percentage of each regressor family on a recording (paper curve-fit table)."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from .common import CliError, Subcommand, add_force, add_no_progress, add_region, check_counts
from .mde_flags import add_mde, add_mde_profile, mde_choice, mde_input, mde_source


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``fit-table``."""
    p.add_argument("--data", required=True, help="recording folder (needs relative and GT depth)")
    p.add_argument("--stride", type=int, default=4, help="use every N-th pixel row and column (default 4)")
    p.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    add_region(p)
    add_mde(p)
    add_mde_profile(
        p,
        what="a re-simulation of the recording's stored scenario (same scene, trajectory and "
        "seed; nothing written) used instead of its stored relative depth",
    )
    p.add_argument("--json", required=True, help="output JSON file")
    add_force(p, what="--json")
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    """Runs ``fit-table``."""
    from ..eval.recording_eval import fit_table, write_json
    from ..io.outputs import check_output

    check_counts(args, "stride", "frames")
    profile, overrides = mde_choice(args)
    check_output(args.json, flag="--json", inputs={"--data": args.data, **mde_input(args.mde)}, force=args.force)
    resimulate = profile is not None or overrides is not None
    if resimulate and args.mde:
        raise CliError("--profile/--mde-set: not with --mde (a re-simulation has the simulated depth model)")
    if resimulate:
        from ..eval.mde_variants import mde_label, resimulated_recording

        source = resimulated_recording(args.data, profile, overrides, max_frames=args.frames)
    else:
        source = mde_source(args.data, args.mde)
    res = fit_table(
        args.data,
        region=args.region,
        stride=args.stride,
        max_frames=args.frames,
        progress=not args.no_progress,
        source=source,
    )
    if resimulate:
        res = dataclasses.replace(res, mde_profile=mde_label(profile, overrides))
    write_json(res.to_json(), args.json)
    for name, f in res.families.items():
        print(
            f"{name:>16}: fit {_percent(f.fit_percent)} (per frame {_percent(f.fit_percent_per_frame)})",
            file=sys.stderr,
        )
    return 0


def _percent(x: float | None) -> str:
    return "- (no samples)" if x is None else f"{x:.2f} %"


COMMAND = Subcommand("fit percentage of each regressor family on a recording (paper curve-fit table)", add_args, run)
