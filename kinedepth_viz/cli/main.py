"""The ``kinedepth-viz`` command line: one subcommand per task, one module per subcommand.

Adding a subcommand takes a module beside this one with ``add_args(parser)`` declaring its flags (the
shared ones through ``common``'s ``add_*`` functions), ``run(args) -> int`` running it (heavy modules
imported inside) and ``COMMAND = Subcommand(help, add_args, run)``, plus one entry in ``SUBCOMMANDS``.
Every subcommand gets ``--help``; any bad input (a flag, a file, a value) ends with exit code 2
(usage: a flag, or an output path refused before the work starts, ``io.outputs``) or 1 (everything
else) and exactly one line on stderr, ``kinedepth-viz: error: <reason>``.
Set ``KINEDEPTH_VIZ_DEBUG=1`` to see tracebacks. See docs/architecture.md.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ..core.errors import debug_enabled, one_line
from ..io.outputs import OutputError
from . import (
    benchmark,
    evaluate,
    export,
    export_mde,
    fit_table,
    generate,
    import_lerobot,
    import_rosbag,
    pick_place,
    results,
    serve,
    serve_live,
    tune,
)
from .common import PROG, CliError, Parser, Subcommand

SUBCOMMANDS: dict[str, Subcommand] = {
    "generate": generate.COMMAND,
    "eval": evaluate.COMMAND,
    "fit-table": fit_table.COMMAND,
    "serve": serve.COMMAND,
    "serve-live": serve_live.COMMAND,
    "export": export.COMMAND,
    "export-mde": export_mde.COMMAND,
    "pick-place": pick_place.COMMAND,
    "benchmark": benchmark.COMMAND,
    "results": results.COMMAND,
    "import-rosbag": import_rosbag.COMMAND,
    "import-lerobot": import_lerobot.COMMAND,
    "tune": tune.COMMAND,
}
"""Subcommand name -> its ``Subcommand`` (the order of ``kinedepth-viz --help``)."""


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one sub-parser per entry of ``SUBCOMMANDS``."""
    parser = Parser(prog=PROG, description="KineDepth-Viz: metric depth from monocular depth and robot kinematics.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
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
    except (CliError, OutputError) as exc:  # a bad flag value, an output path refused before the work
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: error: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI contract: one line, no traceback
        if debug_enabled():
            raise
        print(f"{PROG}: error: {one_line(exc)}", file=sys.stderr)
        return 1


def main() -> None:
    """Console-script entry point (``kinedepth-viz``)."""
    sys.exit(run())


if __name__ == "__main__":
    main()
