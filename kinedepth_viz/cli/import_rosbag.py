"""``kinedepth-viz import-rosbag``: convert a ROS1/ROS2 bag (images, joint states, camera info) into a recording."""

from __future__ import annotations

import argparse
import sys

from .common import Subcommand, add_force, add_no_progress, check_counts, check_robot_files, command_line


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``import-rosbag``."""
    p.add_argument("bag", help="ROS1 .bag file or ROS2 bag folder (or its .db3/.mcap file)")
    p.add_argument("--image-topic", required=True, help="sensor_msgs/Image or CompressedImage topic")
    p.add_argument("--joint-topic", required=True, help="sensor_msgs/JointState topic")
    p.add_argument("--camera-info-topic", default=None, help="sensor_msgs/CameraInfo topic (else K in --extrinsics)")
    p.add_argument("--extrinsics", required=True, help="TOML/JSON with T_cam_base 4x4 (optional K, width, height)")
    p.add_argument("--out", required=True, help="recording folder to write")
    p.add_argument("--robot", default="panda", help="'panda' (default) or a URDF path: gives the joint order")
    p.add_argument(
        "--joint-names", nargs="+", default=None, help="the recording's joint order (instead of the robot's)"
    )
    p.add_argument("--joint-map", nargs="+", default=[], metavar="ROBOT=BAG", help="robot joint name = name in the bag")
    p.add_argument(
        "--joint-default",
        nargs="+",
        default=[],
        metavar="JOINT=VALUE",
        help="constant value for a joint absent from the bag (e.g. panda_finger_joint1=0.04)",
    )
    p.add_argument("--keypoints", default=None, help="keypoint spec TOML (default: the Panda's; required with a URDF)")
    p.add_argument("--stride", type=int, default=1, help="keep every N-th image (default 1)")
    p.add_argument("--max-frames", type=int, default=None, help="write at most N frames")
    p.add_argument(
        "--distortion",
        choices=("undistort", "ignore"),
        default="undistort",
        help="CameraInfo distortion: remap to an ideal pinhole (default) or keep the raw pixels",
    )
    p.add_argument("--rgb-format", choices=("png", "jpeg"), default="png", help="RGB encoding (default png)")
    add_force(p, what="the recording at --out")
    add_no_progress(p)


def run(args: argparse.Namespace) -> int:
    """Runs ``import-rosbag``."""
    from ..io.recording.writer import check_recording_target
    from ..io.rosbag import import_rosbag, parse_assignments
    from ..robot.urdf import PANDA

    check_counts(args, "stride", "max_frames")
    check_robot_files(args)
    inputs = {"bag": args.bag, "--extrinsics": args.extrinsics, "--keypoints": args.keypoints}
    inputs["--robot"] = None if args.robot == PANDA else args.robot
    check_recording_target(args.out, flag="--out", inputs=inputs, force=args.force)
    rep = import_rosbag(
        args.bag,
        args.out,
        image_topic=args.image_topic,
        joint_topic=args.joint_topic,
        camera_info_topic=args.camera_info_topic,
        extrinsics=args.extrinsics,
        robot=args.robot,
        joint_names=args.joint_names,
        joint_map=parse_assignments(args.joint_map, "--joint-map"),
        joint_defaults=parse_assignments(args.joint_default, "--joint-default", float),
        keypoints=args.keypoints,
        stride=args.stride,
        max_frames=args.max_frames,
        distortion=args.distortion,
        rgb_format=args.rgb_format,
        force=args.force,
        progress=not args.no_progress,
        source=command_line(args),
    )
    for note in rep.notes:
        print(f"note: {note}", file=sys.stderr)
    print(
        f"wrote {rep.num_frames} frames ({rep.fps:.3g} fps) of {rep.images_in_bag} images to {rep.path}",
        file=sys.stderr,
    )
    return 0


COMMAND = Subcommand("convert a ROS1/ROS2 bag (images, joint states, camera info) into a recording", add_args, run)
