"""What every ``kinedepth-viz`` subcommand shares: the one-line error rule and the shared flags.

Each flag that more than one subcommand takes (``--method``, ``--support-plane``, ``--region``,
``--mde``/``--mde-onnx``, ``--host``/``--port``, ``--workers``/``--executor``, ``--config``, ``--no-progress``, ``--force``) is declared by
one ``add_*`` function here and checked by one piece of code: ``--method``, ``--support-plane``,
``--region`` and ``--port`` while parsing (their values arrive checked and converted), counts and
``--seed`` by ``check_counts``, output paths by ``io.outputs``. A bad value ends as ``kinedepth-viz: error: --flag: reason`` with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
from collections.abc import Callable, Sequence
from typing import Any

PROG = "kinedepth-viz"


class CliError(Exception):
    """Bad command-line input; the message is printed as one line."""


class Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage + error over two lines."""

    def error(self, message: str) -> None:  # type: ignore[override]
        # argparse writes "argument --x: reason"; the subcommands' own checks "--x: reason": one spelling.
        raise CliError(message.removeprefix("argument "))


@dataclasses.dataclass(frozen=True)
class Subcommand:
    """One ``kinedepth-viz`` subcommand."""

    help: str
    """One-line description shown in ``kinedepth-viz --help``."""
    add_args: Callable[[argparse.ArgumentParser], None]
    """Declares the subcommand's flags."""
    run: Callable[[argparse.Namespace], int | None]
    """Runs it; returns the exit code (None = 0)."""


def command_line(args: argparse.Namespace) -> str:
    """The command as typed (``kinedepth-viz generate --out ...``), for the provenance of what it writes."""
    return shlex.join([PROG, *args.argv])


def check_counts(args: argparse.Namespace, *names: str) -> None:
    """One-line errors for count options that must be > 0 (None: not given) and a negative --seed."""
    for name in names:
        value = getattr(args, name)
        if value is not None and not value > 0:  # not `<= 0`: a NaN --fps fails too
            raise CliError(f"--{name.replace('_', '-')}: must be > 0")
    if (getattr(args, "seed", None) or 0) < 0:
        raise CliError("--seed: must be >= 0")


# ----------------------------------------------------------------------------- --method
@dataclasses.dataclass(frozen=True)
class MethodNames:
    """The names one subcommand's ``--method`` accepts: an argparse ``type`` that checks each value.

    The check is ``presets.check_method``, the one the library functions use, so an unknown name reads
    ``--method: unknown method 'x'; valid: ...`` in every subcommand.
    """

    valid: Callable[[], Sequence[str]]
    """The accepted names, looked up when a value is checked (the registries are imported lazily)."""
    variants: Callable[[], Sequence[str]] = tuple
    """Accepted ``+suffix`` variants (pick-place's ``kf+table``); none by default."""

    def __call__(self, value: str) -> str:
        from ..presets import check_method

        return check_method(value, self.valid(), variants=self.variants(), error=argparse.ArgumentTypeError)


def _app_methods() -> Sequence[str]:
    from ..app.config import METHODS

    return METHODS


def _recording_methods() -> Sequence[str]:
    from ..presets import method_names

    return method_names()


def _benchmark_methods() -> Sequence[str]:
    from ..presets import METHODS

    return tuple(METHODS)


def _pick_methods() -> Sequence[str]:
    from ..pickplace.config import pick_method_names

    return pick_method_names()


def _pick_variants() -> Sequence[str]:
    from ..pickplace.config import METHOD_VARIANTS

    return tuple(METHOD_VARIANTS)


def _tune_methods() -> Sequence[str]:
    from ..tune.objective import tunable_methods

    return tunable_methods()


APP_METHODS = MethodNames(_app_methods)
"""The app's estimators (``app.config.METHODS``): serve, serve-live, export."""
RECORDING_METHODS = MethodNames(_recording_methods)
"""Every ``presets.make_method`` name: eval."""
BENCHMARK_METHODS = MethodNames(_benchmark_methods)
"""The presets of ``presets.METHODS``: benchmark."""
PICK_METHODS = MethodNames(_pick_methods, _pick_variants)
"""``pickplace.config.pick_method_names()`` with a ``+suffix``: pick-place, results --pick-method."""
TUNE_METHODS = MethodNames(_tune_methods)
"""The Kalman presets on the keypoints (``tune.objective.tunable_methods``): tune."""


def add_method(
    p: argparse.ArgumentParser,
    names: MethodNames,
    *,
    help: str,
    many: bool = False,
    default: Any = None,
    flag: str = "--method",
) -> None:
    """``--method NAME`` (``many``: ``NAME [NAME ...]``), each value checked against ``names``."""
    p.add_argument(flag, type=names, nargs="+" if many else None, default=default, help=help)


# ----------------------------------------------------------------------------- --support-plane, --region
class _SupportPlaneAction(argparse.Action):
    """Turns the five numbers into an ``observe.sources.SupportPlane`` (its own check) while parsing."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        from ..observe.sources import SupportPlane

        z, x0, x1, y0, y1 = values
        try:
            setattr(namespace, self.dest, SupportPlane(z, (x0, x1, y0, y1)))
        except ValueError as e:
            raise argparse.ArgumentError(self, str(e)) from None


def add_support_plane(p: argparse.ArgumentParser, *, use: str) -> None:
    """``--support-plane TOP_Z X0 X1 Y0 Y1`` -> ``args.support_plane``: a ``SupportPlane`` or None.

    Args:
        use: what the subcommand does with it, inserted in the help after the rectangle.
    """
    p.add_argument(
        "--support-plane",
        type=float,
        nargs=5,
        default=None,
        action=_SupportPlaneAction,
        metavar=("TOP_Z", "X0", "X1", "Y0", "Y1"),
        help="the plane z = TOP_Z (base frame, m) the robot stands on, visible over the rectangle "
        f"X0..X1 x Y0..Y1{use} (default: the table of a simulator recording)",
    )


class _RegionAction(argparse.Action):
    """Turns the six numbers into an ``eval.metrics.TaskRegion`` (its own check) while parsing."""

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        from ..eval.metrics import TaskRegion

        try:
            setattr(namespace, self.dest, TaskRegion(tuple(values[:3]), tuple(values[3:])))
        except ValueError as e:
            raise argparse.ArgumentError(self, str(e)) from None


def add_region(p: argparse.ArgumentParser) -> None:
    """``--region XMIN YMIN ZMIN XMAX YMAX ZMAX`` -> ``args.region``: a ``TaskRegion`` or None (the default one)."""
    p.add_argument(
        "--region",
        type=float,
        nargs=6,
        metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
        default=None,
        action=_RegionAction,
        help="task-space box in the base frame, metres (default: the default table)",
    )


# ----------------------------------------------------------------------------- --mde (--mde-onnx)
def _mde_spec(value: str) -> Any:  # -> io.mde.spec.ModelSpec
    from ..io.mde.spec import parse_model_spec

    try:
        return parse_model_spec(value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _mde_onnx_spec(value: str) -> Any:  # -> io.mde.spec.ModelSpec
    from ..io.mde.spec import ModelSpec

    if not value:
        raise argparse.ArgumentTypeError("expected an ONNX file, got ''")
    return ModelSpec("onnx", value)


def add_mde(p: argparse.ArgumentParser, *, required: bool = False, help: str | None = None) -> None:
    """``--mde hf:DIR | onnx:FILE`` (``--mde-onnx FILE``: the ONNX alias) -> ``args.mde``: a
    ``io.mde.spec.ModelSpec`` or None. Only the syntax is checked while parsing; ``args.mde.load()`` opens it (its errors name the file)."""
    what = help or (
        "replaces the recording's depth_rel, cached in <recording>.mde-cache/ beside it (the recording is never written)"
    )
    group = p.add_mutually_exclusive_group(required=required)
    group.add_argument(
        "--mde",
        type=_mde_spec,
        default=None,
        metavar="SPEC",
        help="relative-depth model (Depth Anything V2): hf:DIR, a transformers checkpoint folder (the 'hf' "
        "extra; local files only), or onnx:FILE, an ONNX export (kinedepth-viz export-mde); a plain path: a "
        f"folder is hf, a file onnx (docs/depth_models.md); {what}",
    )
    group.add_argument(
        "--mde-onnx", dest="mde", type=_mde_onnx_spec, metavar="MODEL", help="the same as --mde onnx:MODEL"
    )


def mde_input(spec: Any) -> dict[str, str | None]:
    """The ``inputs`` entry of ``io.outputs.check_output`` for ``--mde`` (its file or folder is never written)."""
    return {"--mde": None if spec is None else spec.path}


def mde_source(data: str, spec: Any) -> Any:  # -> io.live.RelativeDepthSource | None
    """The recording with the model's relative depth, or None without --mde (checked to have its own)."""
    from ..io.recording.meta import RecordingError
    from ..io.recording.reader import Recording

    try:
        rec = Recording.open(data)
    except RecordingError:
        return None  # the subcommand opens it again and reports the problem in its own words
    if spec is None:
        if not rec.meta.has_rel:
            raise ValueError(f"{data}: recording has no relative depth: pass --mde hf:DIR or --mde onnx:FILE")
        return None
    from ..io.live import RelativeDepthSource

    return RelativeDepthSource(rec, spec.load())


# ----------------------------------------------------------------------------- --profile, --mde-set
def _profile_name(value: str) -> str:
    from ..sim.mde_profiles import PROFILE_NAMES

    if value not in PROFILE_NAMES:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(map(repr, PROFILE_NAMES))}, got {value!r}")
    return value


_MDE_KEYS_HINT = f"the [mde] keys of a scenario: {PROG} generate --dump-scenario"
"""Where ``--mde-set``'s keys are listed, for its error messages."""


def _mde_assignment(value: str) -> tuple[str, float]:
    key, eq, number = value.partition("=")
    try:
        if not eq or not key.strip():
            raise ValueError
        return key.strip(), float(number)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected KEY=NUMBER ({_MDE_KEYS_HINT}), got {value!r}") from None


def add_mde_profile(p: argparse.ArgumentParser, *, what: str) -> None:
    """``--profile NAME`` (a depth-model profile) and ``--mde-set KEY=NUMBER ...`` (``mde_choice`` checks them)."""
    p.add_argument(
        "--profile",
        type=_profile_name,
        default=None,
        metavar="NAME",
        help=f"depth-model profile of {what}: calibrated or harsh (docs/simulator.md)",
    )
    p.add_argument(
        "--mde-set",
        type=_mde_assignment,
        nargs="+",
        action="extend",  # repeated flags add up (the last one does not silently win)
        default=None,
        metavar="KEY=NUMBER",
        help=f"depth-model numbers of {what} replacing the profile's, e.g. bias_field_amp=0.03",
    )


def mde_choice(args: argparse.Namespace) -> tuple[str | None, dict[str, float] | None]:
    """(profile, overrides) of ``--profile`` / ``--mde-set``; a bad key or value is a one-line ``--mde-set`` error."""
    from ..eval.mde_variants import mde_params
    from ..sim.mde_sim import MdeErrorParams, MdeParamError

    overrides = dict(args.mde_set) if args.mde_set else None
    try:
        mde_params(MdeErrorParams(), args.profile, overrides)
    except MdeParamError as e:
        if e.reason == "unknown key":
            raise CliError(f"--mde-set: {e.key!r} is not a depth-model number ({_MDE_KEYS_HINT})") from None
        raise CliError(f"--mde-set: {e}") from None
    return args.profile, overrides


# ----------------------------------------------------------------------------- --robot, --keypoints
def check_robot_files(args: argparse.Namespace) -> None:
    """``--robot`` ('panda' or a URDF file) and ``--keypoints`` (a file, required with a URDF), checked
    before anything else opens."""
    from pathlib import Path

    from ..robot.urdf import PANDA

    urdf = args.robot not in ("", PANDA)
    if urdf and not Path(args.robot).expanduser().is_file():
        raise CliError(f"--robot {args.robot}: no such file ('panda' or a URDF file)")
    if args.keypoints is not None and not Path(args.keypoints).expanduser().is_file():
        raise CliError(f"--keypoints {args.keypoints}: no such file")
    if urdf and args.keypoints is None:
        raise CliError(f"--robot {args.robot}: a URDF robot needs its keypoint spec: --keypoints FILE")


# ----------------------------------------------------------------------------- --host/--port, --workers, --no-progress
def port_number(text: str) -> int:
    """argparse ``type`` of ``--port``: an int in 0..65535 (0: any free port)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError("must be in 0..65535")
    return port


def add_server(p: argparse.ArgumentParser) -> None:
    """``--host`` and ``--port`` of the app's web server."""
    p.add_argument(
        "--host", type=str, default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)"
    )
    p.add_argument("--port", type=port_number, default=8080, help="port (the next free one if busy)")


def add_workers(p: argparse.ArgumentParser, *, help: str) -> None:
    """``--workers N`` and ``--executor``; ``pool_workers(args)`` gives the count (after ``check_counts``)."""
    p.add_argument("--workers", type=int, default=None, help=f"{help}; with --executor dask: one per CPU core")
    p.add_argument(
        "--executor",
        type=_executor,
        default=None,
        metavar="process|dask|tcp://HOST:PORT",
        help="where the tasks run: process (default: this process or a spawn pool), dask (a local Dask "
        "cluster of --workers processes; the 'dask' extra) or tcp://HOST:PORT (the workers of a running "
        "Dask scheduler); the results are the same on each",
    )


def _executor(text: str) -> Any:  # -> eval.parallel.Executor
    from ..eval.parallel import Executor

    try:
        return Executor.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def pool_workers(args: argparse.Namespace) -> int:
    """``--workers``, or without it 1 (``--executor dask``: the machine's CPU cores)."""
    import os

    if args.workers is not None:
        return args.workers
    kind = getattr(args.executor, "kind", "process")
    return (os.cpu_count() or 1) if kind == "dask" else 1


def add_no_progress(p: argparse.ArgumentParser, *, help: str = "no progress bar") -> None:
    """``--no-progress``: no tqdm bar on stderr."""
    p.add_argument("--no-progress", action="store_true", help=help)


def add_force(p: argparse.ArgumentParser, *, what: str) -> None:
    """``--force``: replace ``what`` where it exists (without it an existing output is an error,
    found before the work starts: ``io.outputs``)."""
    p.add_argument("--force", action="store_true", help=f"replace {what} if it exists")


# ----------------------------------------------------------------------------- --config
def add_config(p: argparse.ArgumentParser, *, use: str) -> None:
    """``--config FILE.toml``: a method file (``tune --best-config`` writes one; ``tune.method_file``)."""
    p.add_argument(
        "--config", metavar="FILE.toml", default=None, help=f"a method and its options in one TOML file, {use}"
    )


def config_method(args: argparse.Namespace) -> tuple[str, Any] | None:
    """(name, ``presets.MethodSpec``) of ``--config``, or None without it; a bad file is a one-line error."""
    if args.config is None:
        return None
    from ..tune.method_file import load_method_file

    try:
        return load_method_file(args.config)
    except ValueError as e:
        raise CliError(str(e)) from None
