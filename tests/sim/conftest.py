"""Fixtures of the renderer tests: a small scenario, and renderers made with no process cache to draw on."""

from __future__ import annotations

import pytest

from kinedepth_viz.robot import raycast
from kinedepth_viz.sim import render, scene
from kinedepth_viz.sim.render import Renderer
from kinedepth_viz.sim.scenario import default_scenario, with_overrides
from kinedepth_viz.sim.scene import SimScene


@pytest.fixture(scope="module")
def small():
    """The default scenario at 160x120."""
    return with_overrides(default_scenario(), width=160, height=120)


def _scratch(sc, robot) -> Renderer:
    scene._STATIC_HITS.clear()
    render._STATIC_IMAGES.clear()
    raycast._GRID_RAYS.clear()
    return Renderer(SimScene(sc, robot))


@pytest.fixture
def scratch():
    """``scratch(scenario, robot)``: a renderer for one frame alone, with the process caches (static hits,
    static image, grid rays) emptied first, so nothing it draws comes from an earlier trial."""
    return _scratch
