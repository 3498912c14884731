"""``kinedepth-viz serve-live``: the browser app on a camera, video or stream (joints from a file, depth from a model)."""

from __future__ import annotations

import argparse
import sys

from .common import (
    APP_METHODS,
    Subcommand,
    add_force,
    add_method,
    add_server,
    check_counts,
    check_robot_files,
    command_line,
)
from .mde_flags import add_mde, mde_input


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``serve-live``."""
    p.add_argument("capture", help="camera device index (0), video file, or stream URL (rtsp://..., http://...)")
    p.add_argument("--calib", required=True, help="camera TOML/JSON: K, width, height and T_cam_base (or T_base_cam)")
    add_mde(p, required=True, help="run on every frame")
    p.add_argument(
        "--joints-from",
        required=True,
        metavar="FILE",
        help="CSV (header t,<joints...>) or NPZ (t, q) of joint angles over the video's time, "
        "interpolated per frame (a driver stand-in; for a real robot use kinedepth_viz.io.live in Python)",
    )
    p.add_argument("--robot", default="panda", help="'panda' (default) or a URDF path")
    p.add_argument("--keypoints", default=None, help="keypoint spec TOML (default: the Panda's; required with a URDF)")
    add_method(p, APP_METHODS, default="kf", help="estimator (as for serve)")
    p.add_argument(
        "--fps", type=float, default=None, help="read at most this many frames per second (default: as they come)"
    )
    p.add_argument(
        "--resize", action="store_true", help="scale frames of another size (same aspect) to the calibration's"
    )
    p.add_argument("--max-frames", type=int, default=None, help="stop after N frames (default: end of the source)")
    p.add_argument(
        "--record",
        metavar="DIR",
        default=None,
        help="also write the session as a recording (RGB, joints, the model's depth_rel bit for bit, calibration, "
        "times) into DIR.partial, renamed to DIR on a clean stop (Ctrl-C, end of the source, --max-frames); after a "
        "crash DIR.partial is kept: kinedepth-viz serve --data DIR.partial --recover",
    )
    add_force(p, what="the recording at --record (and an unfinished DIR.partial)")
    add_server(p)


def run(args: argparse.Namespace) -> int:
    """Runs ``serve-live`` until the source ends, ``--max-frames`` or Ctrl-C."""
    check_counts(args, "fps", "max_frames")
    check_robot_files(args)
    from pathlib import Path

    from ..app.live import serve_live
    from ..io.calibration import load_calibration
    from ..io.live import JointTrajectory, LiveSource
    from ..io.recording.journal import check_live_target
    from ..robot.urdf import PANDA

    if args.record is not None:  # before the camera opens: a refused output costs nothing
        inputs = {"--calib": args.calib, "--joints-from": args.joints_from, **mde_input(args.mde)}
        inputs |= {"--keypoints": args.keypoints, "--robot": None if args.robot == PANDA else args.robot}
        inputs["capture"] = args.capture if Path(args.capture).exists() else None
        check_live_target(args.record, flag="--record", inputs=inputs, force=args.force)

    source = LiveSource(
        args.capture,
        load_calibration(args.calib),
        JointTrajectory.load(args.joints_from),
        model=args.mde.load(),
        fps=args.fps,
        resize=args.resize,
    )

    def started(app) -> None:
        print(f"KineDepth-Viz (live {source.kind}): http://{args.host}:{app.port}", flush=True)

    app = serve_live(
        source,
        method=args.method,
        host=args.host,
        port=args.port,
        robot=args.robot,
        keypoints=args.keypoints,
        max_frames=args.max_frames,
        on_start=started,
        record=args.record,
        force=args.force,
        record_source=command_line(args),
    )
    print(
        f"showed {app.frames_shown} frames ({app.frames_failed} failed, {source.frames_skipped} skipped: "
        "joints not finite)",
        file=sys.stderr,
    )
    if args.record is not None:
        print(f"recorded {app.frames_shown + app.frames_failed} frames to {args.record}", file=sys.stderr)
    return 0


COMMAND = Subcommand(
    "the browser app on a camera, video or stream (joints from a file, depth from a model)", add_args, run
)
