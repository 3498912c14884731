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


def _generate(args: argparse.Namespace) -> int:
    from .sim.scenario import default_scenario_text, load_scenario, with_overrides

    if args.dump_scenario:
        sys.stdout.write(default_scenario_text())
        return 0
    if not args.out:
        raise CliError("generate: --out DIR is required (or --dump-scenario)")
    from .sim.generate import generate

    for name in ("width", "height"):
        if getattr(args, name) is not None and getattr(args, name) <= 0:
            raise CliError(f"--{name}: must be > 0")
    scenario = with_overrides(load_scenario(args.scenario), frames=args.frames, seed=args.seed,
                              width=args.width, height=args.height)
    source = shlex.join([PROG, *args.argv])
    out = generate(args.out, scenario, force=args.force, progress=not args.no_progress, source=source,
                   rgb_format=args.rgb_format)
    print(f"wrote {scenario.frames} frames to {out}", file=sys.stderr)
    return 0


SUBCOMMANDS: dict[str, Subcommand] = {
    "generate": Subcommand("simulate a scenario and write a recording", _generate_args, _generate),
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


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    if isinstance(exc, KeyError) and text.startswith(("'", '"')):
        text = text[1:-1]
    return " ".join(text.split())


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
    except CliError as exc:
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI contract: one line, no traceback
        if os.environ.get("KINEDEPTH_VIZ_DEBUG"):
            raise
        print(f"{PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 1


def main() -> None:
    """Console-script entry point (``kinedepth-viz``)."""
    sys.exit(run())


if __name__ == "__main__":
    main()
