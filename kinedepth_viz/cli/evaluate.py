"""``kinedepth-viz eval``: keypoint and scene depth error of each method on a recording."""

from __future__ import annotations

import argparse
import sys

from .common import (
    RECORDING_METHODS,
    CliError,
    Subcommand,
    add_config,
    add_force,
    add_method,
    add_no_progress,
    add_region,
    add_support_plane,
    check_counts,
    config_method,
)
from .mde_flags import add_mde, mde_input, mde_source


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``eval``."""
    p.add_argument("--data", required=True, help="recording folder (needs relative and GT depth)")
    add_method(
        p, RECORDING_METHODS, many=True, help="estimators (default: kf lstm hybrid lsq affine; none with --config)"
    )
    add_config(p, use="run beside the --method ones (tune --best-config writes one)")
    p.add_argument("--no-oracles", action="store_true", help="skip oracle_poly2 and oracle_affine")
    p.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    p.add_argument("--skip-frames", type=int, default=0, help="step but do not score the first N frames")
    add_support_plane(p, use=", for the *_plane presets")
    add_region(p)
    p.add_argument("--json", required=True, help="output JSON file")
    add_force(p, what="--json")
    add_no_progress(p)
    add_mde(p)


def run(args: argparse.Namespace) -> int:
    """Runs ``eval``."""
    from ..eval.recording_eval import DEFAULT_METHODS, evaluate_recording, write_json
    from ..io.outputs import check_output

    check_counts(args, "frames")
    if args.skip_frames < 0:
        raise CliError("--skip-frames: must be >= 0")
    loaded = config_method(args)
    check_output(args.json, flag="--json", inputs={"--data": args.data, **mde_input(args.mde)}, force=args.force)
    methods = list(args.method or ([] if loaded else DEFAULT_METHODS)) + ([loaded[0]] if loaded else [])
    res = evaluate_recording(
        args.data,
        methods,
        oracles=not args.no_oracles,
        region=args.region,
        max_frames=args.frames,
        skip_frames=args.skip_frames,
        progress=not args.no_progress,
        source=mde_source(args.data, args.mde),
        support_plane=args.support_plane,
        extra_methods=dict([loaded]) if loaded else None,
    )
    write_json(res.to_json(), args.json)
    from ..eval.report_parts import parts_line

    for name, m in res.methods.items():
        print(f"{name:>16}: scene error {m.scene_error_m} m", file=sys.stderr)
        if m.breakdown is not None:
            print(f"{'':>18}{parts_line(m.breakdown.scene, m.breakdown.regions)}", file=sys.stderr)
            nis = m.breakdown.nis
            if nis is not None and nis.mean_nis_per_dof is not None:
                print(
                    f"{'':>18}NIS/n {nis.mean_nis_per_dof:.3g} over {nis.updates} updates, "
                    f"{100 * (nis.in_band_fraction or 0.0):.0f} % inside the central 95 % chi2_n band",
                    file=sys.stderr,
                )
    if res.skipped:
        print(
            f"{'skipped':>16}: {len(res.skipped)} unreadable frames (frames {', '.join(str(i) for i, _ in res.skipped)})",
            file=sys.stderr,
        )
    if res.anchoring is not None:
        print(f"{'anchoring':>16}: {res.anchoring['summary']}", file=sys.stderr)
    return 0


COMMAND = Subcommand("keypoint and scene depth error of each method on a recording", add_args, run)
