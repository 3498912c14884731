"""The ``kinedepth-viz`` command line: one subcommand per task (DESIGN.md, "The CLI").

Adding a subcommand takes a few lines: write ``_NAME_args(parser)`` that declares its flags and
``_NAME(args) -> int`` that runs it (import heavy modules inside), then add one entry to
``SUBCOMMANDS``. Every subcommand gets ``--help``; any bad input (a flag, a file, a value) ends
with exit code 2 (usage) or 1 (everything else) and exactly one line on stderr,
``kinedepth-viz: error: <reason>``. Set ``KINEDEPTH_VIZ_DEBUG=1`` to see tracebacks.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
from collections.abc import Callable, Sequence

from ..core.errors import one_line

PROG = "kinedepth-viz"


class CliError(Exception):
    """Bad command-line input; the message is printed as one line."""


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage + error over two lines."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise CliError(message)


@dataclasses.dataclass(frozen=True)
class Subcommand:
    """One ``kinedepth-viz`` subcommand."""

    help: str
    """One-line description shown in ``kinedepth-viz --help``."""
    add_args: Callable[[argparse.ArgumentParser], None]
    """Declares the subcommand's flags."""
    run: Callable[[argparse.Namespace], int | None]
    """Runs it; returns the exit code (None = 0)."""


# ----------------------------------------------------------------------------- generate
def _generate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=str, help="recording folder to write (required unless --dump-scenario)")
    p.add_argument("--scenario", type=str, default=None, help="scenario TOML file (default: the bundled one)")
    p.add_argument("--frames", type=int, default=None, help="number of frames (overrides the scenario)")
    p.add_argument("--seed", type=int, default=None, help="random seed (overrides the scenario)")
    p.add_argument("--width", type=int, default=None, help="image width; intrinsics scale with it")
    p.add_argument("--height", type=int, default=None, help="image height; intrinsics scale with it")
    p.add_argument("--force", action="store_true", help="replace an existing recording at --out")
    p.add_argument("--rgb-format", choices=("png", "jpeg"), default="png", help="RGB encoding (default png)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--dump-scenario", action="store_true", help="print the default scenario (commented TOML) and exit")


def _check_counts(args: argparse.Namespace, *names: str) -> None:
    """One-line errors for count options that must be > 0 (None: not given) and a negative --seed."""
    for name in names:
        if getattr(args, name) is not None and getattr(args, name) <= 0:
            raise CliError(f"--{name.replace('_', '-')}: must be > 0")
    if (getattr(args, "seed", None) or 0) < 0:
        raise CliError("--seed: must be >= 0")


def _generate(args: argparse.Namespace) -> int:
    from ..sim.scenario import default_scenario_text, load_scenario, with_overrides

    if args.dump_scenario:
        sys.stdout.write(default_scenario_text())
        return 0
    if not args.out:
        raise CliError("generate: --out DIR is required (or --dump-scenario)")
    from ..sim.generate import generate

    _check_counts(args, "width", "height")
    scenario = with_overrides(load_scenario(args.scenario), frames=args.frames, seed=args.seed,
                              width=args.width, height=args.height)
    source = shlex.join([PROG, *args.argv])
    out = generate(args.out, scenario, force=args.force, progress=not args.no_progress, source=source,
                   rgb_format=args.rgb_format)
    print(f"wrote {scenario.frames} frames to {out}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- serve / export (app)
def _serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=str, required=True, help="recording folder to replay")
    p.add_argument("--method", type=str, default="kf", help="estimator: kf, hybrid, lstm, lsq, affine, kf_disparity")
    p.add_argument("--host", type=str, default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (the next free one if busy)")
    p.add_argument("--support-plane", type=float, nargs=5, default=None, metavar=("TOP_Z", "X0", "X1", "Y0", "Y1"),
                   help="the plane z = TOP_Z (base frame, m) the robot stands on, visible over the rectangle "
                        "X0..X1 x Y0..Y1: offers Observations keypoints+plane (default: the table of a "
                        "simulator recording)")
    _mde_onnx_arg(p)


def _mde_onnx_arg(p: argparse.ArgumentParser, *, required: bool = False, help: str | None = None) -> None:
    p.add_argument("--mde-onnx", metavar="MODEL", default=None, required=required,
                   help=help or "ONNX relative-depth model (Depth Anything V2 export); replaces the recording's "
                                "depth_rel, cached in <recording>.mde-cache/ beside it (the recording is never written)")


def _mde_source(data: str, mde_onnx: str | None):  # -> live.RelativeDepthSource | None
    """The recording with the model's relative depth, or None without --mde-onnx (checked to have its own)."""
    from ..io.recording.meta import RecordingError
    from ..io.recording.reader import Recording

    try:
        rec = Recording.open(data)
    except RecordingError:
        return None  # the subcommand opens it again and reports the problem in its own words
    if mde_onnx is None:
        if not rec.meta.has_rel:
            raise ValueError(f"{data}: recording has no relative depth: pass --mde-onnx MODEL")
        return None
    from ..io.live import RelativeDepthSource
    from ..io.mde.onnx import OnnxDepthModel

    return RelativeDepthSource(rec, OnnxDepthModel(mde_onnx))


def _serve(args: argparse.Namespace) -> int:
    from ..app.config import METHODS
    from ..app.server import serve

    if args.method not in METHODS:
        raise CliError(f"--method: unknown estimator {args.method!r}; valid: {', '.join(METHODS)}")
    if not 0 <= args.port <= 65535:
        raise CliError("--port: must be in 0..65535")
    plane = None
    if args.support_plane is not None:
        from ..observe.sources import SupportPlane

        z, x0, x1, y0, y1 = args.support_plane
        try:
            plane = SupportPlane(z, (x0, x1, y0, y1))
        except ValueError as e:
            raise CliError(f"--support-plane: {e}") from None
    serve(args.data, method=args.method, host=args.host, port=args.port, source=_mde_source(args.data, args.mde_onnx),
          support_plane=plane)
    return 0


def _serve_live_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("capture", help="camera device index (0), video file, or stream URL (rtsp://..., http://...)")
    p.add_argument("--calib", required=True, help="camera TOML/JSON: K, width, height and T_cam_base (or T_base_cam)")
    _mde_onnx_arg(p, required=True, help="ONNX relative-depth model (Depth Anything V2 export), run on every frame")
    p.add_argument("--joints-from", required=True, metavar="FILE",
                   help="CSV (header t,<joints...>) or NPZ (t, q) of joint angles over the video's time, "
                        "interpolated per frame (a driver stand-in; for a real robot use kinedepth_viz.io.live in Python)")
    p.add_argument("--robot", default="panda", help="'panda' (default) or a URDF path")
    p.add_argument("--keypoints", default=None, help="keypoint spec TOML (default: the Panda's; required with a URDF)")
    p.add_argument("--method", type=str, default="kf", help="estimator (as for serve)")
    p.add_argument("--fps", type=float, default=None, help="read at most this many frames per second (default: as they come)")
    p.add_argument("--resize", action="store_true", help="scale frames of another size (same aspect) to the calibration's")
    p.add_argument("--max-frames", type=int, default=None, help="stop after N frames (default: end of the source)")
    p.add_argument("--host", type=str, default="127.0.0.1", help="interface to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="port (the next free one if busy)")


def _serve_live(args: argparse.Namespace) -> int:
    from ..app.config import METHODS
    from ..app.live import serve_live
    from ..io.live import JointTrajectory, LiveSource, load_calibration
    from ..io.mde.onnx import OnnxDepthModel

    if args.method not in METHODS:
        raise CliError(f"--method: unknown estimator {args.method!r}; valid: {', '.join(METHODS)}")
    if not 0 <= args.port <= 65535:
        raise CliError("--port: must be in 0..65535")
    if (args.fps is not None and not args.fps > 0) or (args.max_frames is not None and args.max_frames <= 0):
        raise CliError("--fps and --max-frames must be > 0")
    source = LiveSource(args.capture, load_calibration(args.calib), JointTrajectory.load(args.joints_from),
                        model=OnnxDepthModel(args.mde_onnx), fps=args.fps, resize=args.resize)

    def started(app) -> None:
        print(f"KineDepth-Viz (live {source.kind}): http://{args.host}:{app.port}", flush=True)

    app = serve_live(source, method=args.method, host=args.host, port=args.port, robot=args.robot,
                     keypoints=args.keypoints, max_frames=args.max_frames, on_start=started)
    print(f"showed {app.frames_shown} frames ({app.frames_failed} failed, {source.frames_skipped} skipped: "
          "joints not finite)", file=sys.stderr)
    return 0


def _export_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=str, required=True, help="recording folder to replay")
    p.add_argument("--out", type=str, required=True, help="the .viser file to write, e.g. static/demo.viser")
    p.add_argument("--method", type=str, default="kf", help="estimator (as for serve)")
    p.add_argument("--max-points", type=int, default=20_000, help="metric cloud points per frame (file size)")
    p.add_argument("--frames", type=int, default=None, help="export only the first N frames")
    p.add_argument("--client-dir", type=str, default=None, help="also copy viser's client index.html here")


def _export(args: argparse.Namespace) -> int:
    from ..app.config import METHODS
    from ..app.export import export_static

    if args.method not in METHODS:
        raise CliError(f"--method: unknown estimator {args.method!r}; valid: {', '.join(METHODS)}")
    if args.max_points <= 0 or (args.frames is not None and args.frames <= 0):
        raise CliError("--max-points and --frames must be > 0")
    out = export_static(args.data, args.out, method=args.method, max_points=args.max_points,
                        max_frames=args.frames, client_dir=args.client_dir)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB); play: python -m http.server -d DIR_WITH_index.html "
          f"then open http://127.0.0.1:8000/?playbackPath={out.name}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- eval, fit-table
def _region_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--region", type=float, nargs=6, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                   default=None, help="task-space box in the base frame, metres (default: the default table)")


def _eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="recording folder (needs relative and GT depth)")
    p.add_argument("--method", nargs="+", default=None, help="estimators (default: kf lstm hybrid lsq affine)")
    p.add_argument("--no-oracles", action="store_true", help="skip oracle_poly2 and oracle_affine")
    p.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    p.add_argument("--skip-frames", type=int, default=0, help="step but do not score the first N frames")
    p.add_argument("--support-plane", type=float, nargs=5, default=None, metavar=("TOP_Z", "X0", "X1", "Y0", "Y1"),
                   help="the plane z = TOP_Z (base frame, m) the robot stands on, visible over the rectangle "
                        "X0..X1 x Y0..Y1, for the *_plane presets (default: the table of a simulator recording)")
    _region_arg(p)
    p.add_argument("--json", required=True, help="output JSON file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _mde_onnx_arg(p)


def _region(args: argparse.Namespace):  # -> TaskRegion
    from ..eval.metrics import TaskRegion

    return TaskRegion() if args.region is None else TaskRegion(tuple(args.region[:3]), tuple(args.region[3:]))


def _eval(args: argparse.Namespace) -> int:
    from ..eval.recording_eval import DEFAULT_METHODS, evaluate_recording, write_json
    from ..observe.sources import SupportPlane

    plane = None
    if args.support_plane is not None:
        z, x0, x1, y0, y1 = args.support_plane
        plane = SupportPlane(z, (x0, x1, y0, y1))
    res = evaluate_recording(args.data, args.method or DEFAULT_METHODS, oracles=not args.no_oracles,
                             region=_region(args), max_frames=args.frames, skip_frames=args.skip_frames,
                             progress=not args.no_progress, source=_mde_source(args.data, args.mde_onnx),
                             support_plane=plane)
    write_json(res.to_json(), args.json)
    for name, m in res.methods.items():
        print(f"{name:>16}: scene error {m.scene_error_m} m", file=sys.stderr)
    return 0


def _fit_table_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="recording folder (needs relative and GT depth)")
    p.add_argument("--stride", type=int, default=4, help="use every N-th pixel row and column (default 4)")
    p.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    _region_arg(p)
    _mde_onnx_arg(p)
    p.add_argument("--json", required=True, help="output JSON file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _fit_table(args: argparse.Namespace) -> int:
    from ..eval.recording_eval import fit_table, write_json

    res = fit_table(args.data, region=_region(args), stride=args.stride, max_frames=args.frames,
                    progress=not args.no_progress, source=_mde_source(args.data, args.mde_onnx))
    write_json(res.to_json(), args.json)
    for name, f in res.families.items():
        print(f"{name:>16}: fit {f.fit_percent:.2f} % (per frame {f.fit_percent_per_frame:.2f} %)",
              file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- benchmark
def _benchmark_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trajectories", type=int, default=25, help="random trajectories, seeds S..S+N-1 (default 25)")
    p.add_argument("--frames", type=int, default=90, help="frames per trajectory (default 90)")
    p.add_argument("--seed", type=int, default=0, help="first seed S (default 0)")
    p.add_argument("--width", type=int, default=320, help="image width (default 320)")
    p.add_argument("--height", type=int, default=240, help="image height (default 240)")
    p.add_argument("--method", nargs="+", default=None, help="method presets (default: all; oracles always)")
    p.add_argument("--workers", type=int, default=1, help="worker processes, one trajectory each (default 1)")
    p.add_argument("--out", required=True, help="folder for benchmark.json, benchmark.md and the PNG figures")
    p.add_argument("--markdown", default=None, help="write the markdown page here instead of OUT/benchmark.md")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _benchmark(args: argparse.Namespace) -> int:
    from ..eval.benchmark import run_benchmark
    from ..eval.report import best_method, write_report

    _check_counts(args, "trajectories", "frames", "width", "height", "workers")
    res = run_benchmark(args.method, trajectories=args.trajectories, seed=args.seed, frames=args.frames,
                        width=args.width, height=args.height, workers=args.workers, progress=not args.no_progress)
    paths = write_report(res, args.out, markdown=args.markdown, command=shlex.join([PROG, *args.argv]))
    for name, m in res.methods.items():
        print(f"{name:>22}: scene error {100 * (m.scene_error_m or float('nan')):.1f} cm", file=sys.stderr)
    print(f"best: {best_method(res)}; {res.wall_s:.0f} s; wrote {paths['markdown']} and {args.out}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- pick-place
def _pick_place_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int, default=25, help="placements per method (default 25, configs cycle easy/intermediate/hard)")
    p.add_argument("--seed", type=int, default=0, help="seed of the placements and the simulated MDE (default 0)")
    p.add_argument("--method", nargs="+", default=None,
                   help="estimators, benchmark presets and/or 'oracle' (default: kf lstm hybrid lsq affine "
                        "kf_disparity_slow kf_disparity_surface oracle); a suffix picks the final approach: "
                        "+table (grasp aligned in pixels, height from the known table), +tablecup (the same for "
                        "placing over the cup), +image, +imagecup (depth difference from the regressor)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (spawn, 1 torch thread each)")
    p.add_argument("--json", required=True, help="output JSON file")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _pick_place(args: argparse.Namespace) -> int:
    import json

    from ..pickplace.config import DEFAULT_METHODS
    from ..pickplace.run import run_pick_place

    _check_counts(args, "trials", "workers")
    res = run_pick_place(trials=args.trials, seed=args.seed, methods=args.method or DEFAULT_METHODS,
                         workers=args.workers, progress=not args.no_progress)
    with open(args.json, "w", encoding="utf-8") as f:
        json.dump(res.to_json(), f, indent=1)
    for name, m in res.methods.items():
        print(f"{name:>8}: success {m.success_rate:.0%} {m.by_config}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- results
def _results_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--markdown", default="docs/results.md", help="the results page (default docs/results.md)")
    p.add_argument("--figures", default="docs/results",
                   help="folder of the figures and of each part's JSON (default docs/results)")
    p.add_argument("--trajectories", type=int, default=25, help="Table I: random trajectories (default 25)")
    p.add_argument("--frames", type=int, default=90, help="Table I: frames per trajectory (default 90)")
    p.add_argument("--trials", type=int, default=25, help="Table II: placements per method (default 25)")
    p.add_argument("--seed", type=int, default=0, help="first trajectory seed and pick-place seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="worker processes for Table I and II (default 1)")
    p.add_argument("--fit-data", default="demo_data/panda_random",
                   help="recording of the curve-fit table (default demo_data/panda_random)")
    p.add_argument("--fit-frames", type=int, default=60, help="curve-fit table: first N frames (default 60)")
    from ..results import PARTS, RESULTS_PICKPLACE_METHODS

    p.add_argument("--pick-method", nargs="+", default=None,
                   help=f"Table II's methods (default: {' '.join(RESULTS_PICKPLACE_METHODS)})")
    p.add_argument("--reuse", nargs="+", default=[], choices=PARTS,
                   help="re-render these parts from their saved JSON instead of running them")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _results(args: argparse.Namespace) -> int:
    from ..results import RESULTS_PICKPLACE_METHODS, run_results

    _check_counts(args, "trajectories", "frames", "trials", "workers", "fit_frames")
    out = run_results(args.markdown, args.figures, trajectories=args.trajectories, frames=args.frames,
                      trials=args.trials, seed=args.seed, workers=args.workers, fit_data=args.fit_data,
                      fit_frames=args.fit_frames, pickplace_methods=args.pick_method or RESULTS_PICKPLACE_METHODS,
                      reuse=args.reuse, progress=not args.no_progress, command=shlex.join([PROG, *args.argv]))
    print(f"wrote {out['markdown']} (figures and JSON in {out['figures']})", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- import-rosbag
def _import_rosbag_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS1 .bag file or ROS2 bag folder (or its .db3/.mcap file)")
    p.add_argument("--image-topic", required=True, help="sensor_msgs/Image or CompressedImage topic")
    p.add_argument("--joint-topic", required=True, help="sensor_msgs/JointState topic")
    p.add_argument("--camera-info-topic", default=None, help="sensor_msgs/CameraInfo topic (else K in --extrinsics)")
    p.add_argument("--extrinsics", required=True, help="TOML/JSON with T_cam_base 4x4 (optional K, width, height)")
    p.add_argument("--out", required=True, help="recording folder to write")
    p.add_argument("--robot", default="panda", help="'panda' (default) or a URDF path: gives the joint order")
    p.add_argument("--joint-names", nargs="+", default=None, help="the recording's joint order (instead of the robot's)")
    p.add_argument("--joint-map", nargs="+", default=[], metavar="ROBOT=BAG", help="robot joint name = name in the bag")
    p.add_argument("--joint-default", nargs="+", default=[], metavar="JOINT=VALUE",
                   help="constant value for a joint absent from the bag (e.g. panda_finger_joint1=0.04)")
    p.add_argument("--keypoints", default=None, help="keypoint spec TOML (default: the Panda's; required with a URDF)")
    p.add_argument("--stride", type=int, default=1, help="keep every N-th image (default 1)")
    p.add_argument("--max-frames", type=int, default=None, help="write at most N frames")
    p.add_argument("--distortion", choices=("undistort", "ignore"), default="undistort",
                   help="CameraInfo distortion: remap to an ideal pinhole (default) or keep the raw pixels")
    p.add_argument("--rgb-format", choices=("png", "jpeg"), default="png", help="RGB encoding (default png)")
    p.add_argument("--force", action="store_true", help="replace an existing recording at --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _import_rosbag(args: argparse.Namespace) -> int:
    from ..io.rosbag import import_rosbag, parse_assignments

    rep = import_rosbag(
        args.bag, args.out, image_topic=args.image_topic, joint_topic=args.joint_topic,
        camera_info_topic=args.camera_info_topic, extrinsics=args.extrinsics, robot=args.robot,
        joint_names=args.joint_names, joint_map=parse_assignments(args.joint_map, "--joint-map"),
        joint_defaults=parse_assignments(args.joint_default, "--joint-default", float), keypoints=args.keypoints,
        stride=args.stride, max_frames=args.max_frames, distortion=args.distortion, rgb_format=args.rgb_format,
        force=args.force, progress=not args.no_progress, source=shlex.join([PROG, *args.argv]))
    for note in rep.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"wrote {rep.num_frames} frames ({rep.fps:.3g} fps) of {rep.images_in_bag} images to {rep.path}", file=sys.stderr)
    return 0


SUBCOMMANDS: dict[str, Subcommand] = {
    "generate": Subcommand("simulate a scenario and write a recording", _generate_args, _generate),
    "eval": Subcommand("keypoint and scene depth error of each method on a recording", _eval_args, _eval),
    "fit-table": Subcommand("fit percentage of each regressor family on a recording (paper curve-fit table)",
                            _fit_table_args, _fit_table),
    "serve": Subcommand("the browser app: replay a recording with live metric depth", _serve_args, _serve),
    "serve-live": Subcommand("the browser app on a camera, video or stream (joints from a file, depth from ONNX)",
                             _serve_live_args, _serve_live),
    "export": Subcommand("write a static .viser scene of a replay (no Python server needed)", _export_args, _export),
    "pick-place": Subcommand("closed-loop marker pick-and-place in simulation (paper Table II)",
                             _pick_place_args, _pick_place),
    "benchmark": Subcommand("Table I over many simulated trajectories: markdown, JSON, PNG figures",
                            _benchmark_args, _benchmark),
    "results": Subcommand("docs/results.md: Table I, the curve-fit table and Table II in one run",
                          _results_args, _results),
    "import-rosbag": Subcommand("convert a ROS1/ROS2 bag (images, joint states, camera info) into a recording",
                                _import_rosbag_args, _import_rosbag),
}


# ----------------------------------------------------------------------------- entry point
def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one sub-parser per entry of ``SUBCOMMANDS``."""
    parser = _Parser(prog=PROG, description="KineDepth-Viz: metric depth from monocular depth and robot kinematics.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, cmd in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.add_args(p)
        p.set_defaults(_run=cmd.run)
    return parser


def run(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the subcommand, return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
        if not getattr(args, "_run", None):
            raise CliError(f"a command is required: {', '.join(SUBCOMMANDS)} (see {PROG} --help)")
        args.argv = argv
        code = args._run(args)
        return 0 if code is None else int(code)
    except SystemExit as exc:  # --help and --version exit through argparse
        return exc.code if isinstance(exc.code, int) else 0
    except CliError as exc:
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI contract: one line, no traceback
        if os.environ.get("KINEDEPTH_VIZ_DEBUG"):
            raise
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return 1


def main() -> None:
    """Console-script entry point (``kinedepth-viz``)."""
    sys.exit(run())


if __name__ == "__main__":
    main()
