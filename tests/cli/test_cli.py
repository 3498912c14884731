"""The command line's contract: every subcommand has --help and fails in one line; shared flags are shared."""

from __future__ import annotations

import argparse

import pytest

from kinedepth_viz.cli.common import MethodNames
from kinedepth_viz.cli.main import SUBCOMMANDS, build_parser, run

# The required arguments of each subcommand (values need not exist: parsing fails first).
REQUIRED: dict[str, list[str]] = {
    "generate": [],
    "eval": ["--data", "d", "--json", "j"],
    "fit-table": ["--data", "d", "--json", "j"],
    "serve": ["--data", "d"],
    "serve-live": ["cam", "--calib", "c", "--mde-onnx", "m", "--joints-from", "j"],
    "export": ["--data", "d", "--out", "o"],
    "export-mde": ["--hf", "d", "--out", "o"],
    "pick-place": ["--json", "j"],
    "benchmark": ["--out", "o"],
    "results": [],
    "import-rosbag": ["bag", "--image-topic", "a", "--joint-topic", "b", "--extrinsics", "e", "--out", "o"],
    "import-lerobot": ["ds", "--episode", "0", "--camera", "k", "--state-joints", "j", "--calib", "c", "--out", "o"],
    "tune": ["--data", "d", "--method", "kf", "--trials", "1", "--json", "j", "--best-config", "b"],
}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kinedepth-viz: error: "), err
    return err[0]


def test_every_subcommand_is_covered() -> None:
    assert set(REQUIRED) == set(SUBCOMMANDS) == set(_subparsers())


@pytest.mark.parametrize("name", list(SUBCOMMANDS))
def test_help_and_bad_flag(name: str, capsys) -> None:
    assert run([name, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: kinedepth-viz {name} ") and SUBCOMMANDS[name].help in " ".join(out.split())
    assert run([name, *REQUIRED[name], "--no-such-flag"]) == 2
    assert _error_line(capsys) == "kinedepth-viz: error: unrecognized arguments: --no-such-flag"
    if REQUIRED[name]:  # a missing required argument: the same rule
        assert run([name]) == 2
        assert "the following arguments are required" in _error_line(capsys)


def test_top_level_help_lists_every_subcommand(capsys) -> None:
    assert run(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in SUBCOMMANDS)
    assert run([]) == 2 and "a command is required" in _error_line(capsys)


def test_every_method_flag_uses_the_shared_check() -> None:
    flags = {}
    for name, p in _subparsers().items():
        for a in p._actions:
            if {"--method", "--pick-method"} & set(a.option_strings):
                assert isinstance(a.type, MethodNames), (name, a.option_strings)
                flags[name] = a.type
    assert set(flags) == {"serve", "serve-live", "export", "eval", "benchmark", "pick-place", "results", "tune"}


@pytest.mark.parametrize(
    "argv",
    [
        ["serve", "--data", "d", "--method", "nope"],
        ["serve-live", *REQUIRED["serve-live"], "--method", "nope"],
        ["export", *REQUIRED["export"], "--method", "nope"],
        ["eval", *REQUIRED["eval"], "--method", "kf", "nope"],
        ["benchmark", *REQUIRED["benchmark"], "--method", "nope"],
        ["pick-place", *REQUIRED["pick-place"], "--method", "nope"],
        ["tune", *REQUIRED["tune"], "--method", "nope"],
        ["results", "--pick-method", "nope"],
    ],
)
def test_unknown_method_is_one_usage_error(argv: list[str], capsys) -> None:
    """Every --method rejects an unknown name while parsing, in the same words (only the valid list differs)."""
    assert run(argv) == 2
    flag = "--pick-method" if "--pick-method" in argv else "--method"
    assert _error_line(capsys).startswith(f"kinedepth-viz: error: {flag}: unknown method 'nope'; valid: kf, ")


def test_method_check_is_the_library_check(capsys) -> None:
    """The CLI says what the library functions say, behind the flag's name."""
    from kinedepth_viz.eval.benchmark import run_benchmark
    from kinedepth_viz.pickplace.run import run_pick_place
    from kinedepth_viz.presets import make_method

    cases = [
        (["eval", *REQUIRED["eval"], "--method", "nope"], lambda: make_method("nope")),
        (["benchmark", *REQUIRED["benchmark"], "--method", "nope"], lambda: run_benchmark(["nope"])),
        (["benchmark", *REQUIRED["benchmark"], "--method", "oracle_poly2"], lambda: run_benchmark(["oracle_poly2"])),
        (["pick-place", *REQUIRED["pick-place"], "--method", "kf+nope"], lambda: run_pick_place(methods=["kf+nope"])),
    ]
    for argv, library in cases:
        assert run(argv) == 2
        line = _error_line(capsys)
        with pytest.raises(ValueError) as exc:
            library()
        assert line == f"kinedepth-viz: error: --method: {exc.value}", argv
    # eval and benchmark accept the same presets: the very same line
    assert run(["eval", *REQUIRED["eval"], "--method", "nope"]) == 2
    eval_line = _error_line(capsys)
    assert run(["benchmark", *REQUIRED["benchmark"], "--method", "nope"]) == 2
    assert _error_line(capsys) == eval_line


@pytest.mark.parametrize(
    "flag, values, commands",
    [
        ("--support-plane", ["0", "1", "0", "-1", "1"], ["serve", "eval"]),
        ("--region", ["0", "0", "0", "-1", "1", "1"], ["eval", "fit-table"]),
        ("--port", ["70000"], ["serve", "serve-live"]),
    ],
)
def test_shared_flags_fail_alike_while_parsing(flag: str, values: list[str], commands: list[str], capsys) -> None:
    lines = set()
    for name in commands:
        assert run([name, *REQUIRED[name], flag, *values]) == 2
        lines.add(_error_line(capsys))
    assert len(lines) == 1 and lines.pop().startswith(f"kinedepth-viz: error: {flag}: ")


@pytest.mark.parametrize(
    "flag",
    [
        "--support-plane",
        "--region",
        "--mde",
        "--mde-onnx",
        "--host",
        "--port",
        "--workers",
        "--executor",
        "--config",
        "--no-progress",
        "--force",
    ],
)
def test_shared_flags_are_declared_alike(flag: str) -> None:
    """One ``add_*`` function per shared flag: the same action class, type, nargs and metavar everywhere."""
    seen = {}
    for name, p in _subparsers().items():
        for a in p._actions:
            if flag in a.option_strings:
                seen[name] = (type(a), a.type, a.nargs, a.metavar, tuple(a.option_strings))
    assert len(seen) >= 2 and len(set(seen.values())) == 1, seen


def test_shared_flags_arrive_converted() -> None:
    from kinedepth_viz.eval.metrics import TaskRegion
    from kinedepth_viz.observe.sources import SupportPlane

    args = build_parser().parse_args(
        [
            "eval",
            *REQUIRED["eval"],
            "--support-plane",
            "0",
            "-1",
            "1",
            "-1",
            "1",
            "--region",
            "-1",
            "-1",
            "0",
            "1",
            "1",
            "1",
            "--method",
            "kf",
            "kf_slow",
        ]
    )
    assert args.support_plane == SupportPlane(0.0, (-1.0, 1.0, -1.0, 1.0))
    assert args.region == TaskRegion((-1.0, -1.0, 0.0), (1.0, 1.0, 1.0))
    assert args.method == ["kf", "kf_slow"]
    args = build_parser().parse_args(["pick-place", "--json", "j", "--method", "oracle", "kf+tablecup"])
    assert args.method == ["oracle", "kf+tablecup"]
    assert build_parser().parse_args(["serve", "--data", "d", "--port", "0"]).port == 0


def test_count_checks(capsys) -> None:
    for argv, flag in (
        (["serve-live", *REQUIRED["serve-live"], "--fps", "nan"], "--fps"),
        (["export", *REQUIRED["export"], "--max-points", "0"], "--max-points"),
        (["benchmark", *REQUIRED["benchmark"], "--workers", "0"], "--workers"),
        (["pick-place", *REQUIRED["pick-place"], "--seed", "-1"], "--seed"),
    ):
        assert run(argv) == 2
        assert _error_line(capsys).startswith(f"kinedepth-viz: error: {flag}: must be ")


def test_repeated_mde_set_flags_add_up() -> None:
    """``--mde-set a=1 --mde-set b=2 c=3`` sets all three (a repeated flag must not drop the earlier ones)."""
    from kinedepth_viz.cli.main import build_parser
    from kinedepth_viz.cli.mde_flags import mde_choice

    argv = ["benchmark", "--out", "x", "--mde-set", "noise_std=0.01", "--mde-set", "jump_prob=0.02", "gamma=1.05"]
    _, overrides = mde_choice(build_parser().parse_args(argv))
    assert overrides == {"noise_std": 0.01, "jump_prob": 0.02, "gamma": 1.05}
