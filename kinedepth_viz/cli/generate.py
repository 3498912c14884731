"""``kinedepth-viz generate``: simulate a scenario and write a recording (or print the default scenario)."""

from __future__ import annotations

import argparse
import sys

from .common import CliError, Subcommand, add_force, add_no_progress, check_counts, command_line


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``generate``."""
    p.add_argument("--out", type=str, help="recording folder to write (required unless --dump-scenario)")
    p.add_argument("--scenario", type=str, default=None, help="scenario TOML file (default: the bundled one)")
    p.add_argument("--frames", type=int, default=None, help="number of frames (overrides the scenario)")
    p.add_argument("--seed", type=int, default=None, help="random seed (overrides the scenario)")
    p.add_argument("--width", type=int, default=None, help="image width; intrinsics scale with it")
    p.add_argument("--height", type=int, default=None, help="image height; intrinsics scale with it")
    add_force(p, what="the recording at --out")
    p.add_argument("--rgb-format", choices=("png", "jpeg"), default="png", help="RGB encoding (default png)")
    add_no_progress(p)
    p.add_argument("--dump-scenario", action="store_true", help="print the default scenario (commented TOML) and exit")


def run(args: argparse.Namespace) -> int:
    """Runs ``generate``."""
    from ..sim.scenario import default_scenario_text, load_scenario, with_overrides

    if args.dump_scenario:
        sys.stdout.write(default_scenario_text())
        return 0
    if not args.out:
        raise CliError("generate: --out DIR is required (or --dump-scenario)")
    from ..io.recording.writer import check_recording_target
    from ..sim.generate import generate

    check_counts(args, "width", "height")
    scenario = with_overrides(
        load_scenario(args.scenario), frames=args.frames, seed=args.seed, width=args.width, height=args.height
    )
    files = scenario.input_files()
    inputs = {"--scenario": args.scenario} | {f"{k} of --scenario": v for k, v in files.items() if k != "scenario"}
    check_recording_target(args.out, flag="--out", inputs=inputs, force=args.force)
    out = generate(
        args.out,
        scenario,
        force=args.force,
        progress=not args.no_progress,
        source=command_line(args),
        rgb_format=args.rgb_format,
    )
    print(f"wrote {scenario.frames} frames to {out}", file=sys.stderr)
    return 0


COMMAND = Subcommand("simulate a scenario and write a recording", add_args, run)
