"""Scenario sizes beyond ``core.limits`` are refused in one line before anything is rendered."""

from __future__ import annotations

import pytest

from kinedepth_viz.sim.scenario import default_scenario, with_overrides
from kinedepth_viz.sim.scenario_parse import parse_scenario
from kinedepth_viz.sim.scenario_spec import ScenarioError


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(width=1), "--width/--height: image size 1x240 px outside the limits (each side 16..8192 px)"),
        (dict(width=1, height=1), "--width/--height: image size 1x1 px outside the limits (each side 16..8192 px)"),
        (dict(width=100_000, height=100_000), "--width/--height: image size 100000x100000 px outside the limits"),
        (dict(width=8000, height=6000), "--width/--height: image size 8000x6000 px = 45.8 Mpx beyond the limit"),
        (dict(frames=10**12), "--frames: 1000000000000 beyond the limit of 100000 frames"),
    ],
)
def test_overrides_beyond_the_limits_are_refused(overrides, message):
    with pytest.raises(ScenarioError) as e:
        with_overrides(default_scenario(), **overrides)
    assert str(e.value).startswith(message), str(e.value)
    with_overrides(default_scenario(), width=16, height=16, frames=100_000)  # the limits themselves pass


@pytest.mark.parametrize(
    "toml, message",
    [
        ("[camera]\nwidth = 8\nheight = 8\n", "s.toml: camera.width x camera.height: image size 8x8 px outside"),
        ("[camera]\nwidth = 100000\nheight = 100000\n", "s.toml: camera.width x camera.height: image size 100000x"),
        ("frames = 1000000000000\n", "s.toml: frames: 1000000000000 beyond the limit of 100000 frames"),
    ],
)
def test_scenario_files_beyond_the_limits_are_refused(toml, message):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(toml, source="s.toml")
    assert str(e.value).startswith(message) and "\n" not in str(e.value), str(e.value)
