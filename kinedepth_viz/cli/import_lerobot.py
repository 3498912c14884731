"""``kinedepth-viz import-lerobot``: one episode of a LeRobot v3 dataset (parquet + mp4) into a recording."""

from __future__ import annotations

import argparse
import sys

from .common import Subcommand, add_force, check_robot_files, command_line


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``import-lerobot``."""
    p.add_argument("dataset", metavar="DATASET_DIR", help="LeRobot v3 dataset folder (meta/info.json, data/, videos/)")
    p.add_argument("--episode", type=int, required=True, metavar="N", help="episode_index to import")
    p.add_argument("--camera", required=True, metavar="KEY", help="video feature, e.g. observation.images.front")
    p.add_argument(
        "--state-joints",
        nargs="+",
        required=True,
        metavar="NAME",
        help="one URDF joint name per entry of the state vector, in order ('-' skips an entry, e.g. a gripper "
        "width); commas work too: panda_joint1,...,panda_joint7,-",
    )
    p.add_argument("--calib", required=True, help="camera TOML/JSON: K, width, height (the video's) and T_cam_base")
    p.add_argument("--out", required=True, help="recording folder to write")
    p.add_argument(
        "--state-key", default="observation.state", help="feature holding joint positions (default observation.state)"
    )
    p.add_argument(
        "--joint-default",
        nargs="+",
        default=[],
        metavar="JOINT=VALUE",
        help="constant value of a robot joint the state lacks (e.g. panda_finger_joint1=0.04)",
    )
    p.add_argument("--robot", default="panda", help="'panda' (default) or a URDF path: gives the joint order")
    p.add_argument("--keypoints", default=None, help="keypoint spec TOML (default: the Panda's; required with a URDF)")
    p.add_argument("--rgb-format", choices=("png", "jpeg"), default="png", help="RGB encoding (default png)")
    add_force(p, what="the recording at --out")


def run(args: argparse.Namespace) -> int:
    """Runs ``import-lerobot``."""
    from ..io.lerobot.importer import import_lerobot
    from ..io.recording.writer import check_recording_target
    from ..io.rosbag import parse_assignments
    from ..robot.urdf import PANDA
    from .common import CliError

    if args.episode < 0:
        raise CliError("--episode: must be >= 0")
    check_robot_files(args)
    inputs = {"DATASET_DIR": args.dataset, "--calib": args.calib, "--keypoints": args.keypoints}
    inputs["--robot"] = None if args.robot == PANDA else args.robot
    check_recording_target(args.out, flag="--out", inputs=inputs, force=args.force)
    try:
        defaults = parse_assignments(args.joint_default, "--joint-default", float)
    except ValueError as e:
        raise CliError(str(e)) from None
    rep = import_lerobot(
        args.dataset,
        args.out,
        episode=args.episode,
        camera_key=args.camera,
        state_joints=args.state_joints,
        calib=args.calib,
        state_key=args.state_key,
        joint_defaults=defaults,
        robot=args.robot,
        keypoints=args.keypoints,
        rgb_format=args.rgb_format,
        force=args.force,
        source=command_line(args),
    )
    print(
        f"wrote {rep.num_frames} frames ({rep.fps:.3g} fps) of episode {args.episode} from {rep.video} to {rep.path} "
        f"(frame/row times within {rep.max_time_offset_s * 1e3:.2f} ms); no depth_rel yet: serve or eval it "
        "with --mde hf:DIR or --mde onnx:FILE",
        file=sys.stderr,
    )
    return 0


COMMAND = Subcommand("convert one episode of a LeRobot v3 dataset (parquet + mp4) into a recording", add_args, run)
