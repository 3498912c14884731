"""Degenerate and unbounded sizes on the command line: refused in one line before any work or output."""

from __future__ import annotations

import pytest

from kinedepth_viz.cli.main import run


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["generate", "--width", "1"],
            "--width/--height: image size 1x240 px outside the limits (each side 16..8192 px)",
        ),
        (["generate", "--frames", "1000000000000"], "--frames: 1000000000000 beyond the limit of 100000 frames"),
        (["benchmark", "--width", "1", "--height", "1"], "--width/--height: image size 1x1 px outside the limits"),
        (["benchmark", "--frames", "1000000000000"], "--frames: 1000000000000 beyond the limit of 100000 frames"),
        (["benchmark", "--width", "100000", "--height", "100000"], "--width/--height: image size 100000x100000 px"),
    ],
)
def test_sizes_beyond_the_limits_are_refused_before_any_work(args, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert run([*args, "--out", str(out), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"kinedepth-viz: error: {message}"), err
    assert not out.exists() and not (tmp_path / "out.partial").exists()
