"""``kinedepth-viz export``: a static ``.viser`` scene of a replay, played without a Python server."""

from __future__ import annotations

import argparse
import sys

from .common import APP_METHODS, Subcommand, add_force, add_method, check_counts


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``export``."""
    p.add_argument("--data", type=str, required=True, help="recording folder to replay")
    p.add_argument("--out", type=str, required=True, help="the .viser file to write, e.g. static/demo.viser")
    add_method(p, APP_METHODS, default="kf", help="estimator (as for serve)")
    p.add_argument("--max-points", type=int, default=20_000, help="metric cloud points per frame (file size)")
    p.add_argument("--frames", type=int, default=None, help="export only the first N frames")
    p.add_argument("--client-dir", type=str, default=None, help="also copy viser's client index.html here")
    p.add_argument(
        "--html",
        action="store_true",
        help="also write a self-contained HTML replay beside --out (same name, .html; opens from disk, no server)",
    )
    add_force(p, what="--out (and --client-dir's index.html)")


def run(args: argparse.Namespace) -> int:
    """Runs ``export``."""
    check_counts(args, "max_points", "frames")
    from ..app.export import export_outputs, export_static
    from ..io.outputs import check_outputs

    check_outputs(
        export_outputs(args.out, args.client_dir, flags=("--out", "--client-dir"), html=args.html),
        inputs={"--data": args.data},
        force=args.force,
    )
    out = export_static(
        args.data,
        args.out,
        method=args.method,
        max_points=args.max_points,
        max_frames=args.frames,
        client_dir=args.client_dir,
        force=args.force,
        html=args.html,
    )
    if args.html:
        from ..app.export import html_path

        print(f"wrote {html_path(out)} (self-contained: open it in a browser)", file=sys.stderr)
    print(
        f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB); play: python -m http.server -d DIR_WITH_index.html "
        f"then open http://127.0.0.1:8000/?playbackPath={out.name}",
        file=sys.stderr,
    )
    return 0


COMMAND = Subcommand("write a static .viser scene of a replay (no Python server needed)", add_args, run)
