"""What every ``kinedepth-viz`` subcommand shares: the one-line error rule and the shared flags.

Each flag that more than one subcommand takes (``--method``, ``--support-plane``, ``--region``,
``--host``/``--port``, ``--workers``/``--executor``, ``--config``, ``--no-progress``, ``--force``) is declared by
one ``add_*`` function here (the depth-model flags ``--mde``/``--mde-onnx`` and ``--profile``/``--mde-set`` in
``mde_flags``) and checked by one piece of code: ``--method``, ``--support-plane``,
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
