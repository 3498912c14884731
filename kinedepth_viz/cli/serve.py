"""``kinedepth-viz serve``: the browser app replaying a recording with live metric depth."""

from __future__ import annotations

import argparse

from .common import APP_METHODS, Subcommand, add_mde_onnx, add_method, add_server, add_support_plane, mde_source


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``serve``."""
    from ..app.config import METHODS

    p.add_argument("--data", type=str, required=True, help="recording folder to replay")
    add_method(p, APP_METHODS, default="kf", help=f"estimator: {', '.join(METHODS)}")
    add_server(p)
    add_support_plane(p, use=": offers Observations keypoints+plane")
    add_mde_onnx(p)
    p.add_argument(
        "--settings",
        type=str,
        default=None,
        metavar="FILE",
        help="settings JSON to start from if it exists (method, Σ, colours, ...); the app's Save settings writes it",
    )


def _scenario_plane(data: str):  # -> SupportPlane | None
    """A simulator recording's table top (offered as keypoints+plane), None for other recordings."""
    from ..io.recording.reader import Recording
    from ..sim.scenario import recording_support_plane

    try:
        return recording_support_plane(Recording.open(data).meta.scenario_toml, source=data)
    except Exception:  # a real recording, or one that does not open: serve says why, or goes on without
        return None


def run(args: argparse.Namespace) -> int:
    """Runs ``serve`` until Ctrl-C."""
    from ..app.server import serve

    plane = args.support_plane if args.support_plane is not None else _scenario_plane(args.data)
    serve(
        args.data,
        method=args.method,
        host=args.host,
        port=args.port,
        source=mde_source(args.data, args.mde_onnx),
        support_plane=plane,
        settings=args.settings,
    )
    return 0


COMMAND = Subcommand("the browser app: replay a recording with live metric depth", add_args, run)
