"""Fixtures shared across the test rooms: the Panda, the test arm, tiny recordings.

Session-scoped: each is built once per run and handed to every test that asks, so tests must not change
them. A test that mutates robot state (e.g. ``robot.urdf.update_cfg``, which moves yourdfpy's scene graph)
loads its own instance instead. Plain helper functions live in ``support.py`` (``from support import ...``).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from support import TEST_ARM_KEYPOINTS, TEST_ARM_URDF, make_recording

from kinedepth_viz.robot.keypoint_spec import KeypointSpec, load_keypoint_spec
from kinedepth_viz.robot.model import RobotModel


# ----------------------------------------------------------------------------- robots
@pytest.fixture(scope="session")
def panda() -> RobotModel:
    """The Franka Panda from example-robot-data with collision meshes (``RobotModel.load()``)."""
    return RobotModel.load()


@pytest.fixture(scope="session")
def arm() -> RobotModel:
    """The test arm (``urdf/test_arm.urdf``: three revolute joints, primitive links, a mimic finger)."""
    return RobotModel.load(TEST_ARM_URDF)


@pytest.fixture(scope="session")
def arm_spec(arm: RobotModel) -> tuple[KeypointSpec, ...]:
    """The test arm's keypoints (``urdf/test_arm_keypoints.toml``), checked against its links."""
    return load_keypoint_spec(TEST_ARM_KEYPOINTS, link_names=arm.link_names)


# ----------------------------------------------------------------------------- recordings
@pytest.fixture(scope="session")
def tiny_plane_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``support.make_recording`` with 6 frames of 160x120: GT = the plane z = 0, rel = 1 / GT, no scenario."""
    return make_recording(tmp_path_factory.mktemp("plane_rec") / "rec", frames=6, width=160, height=120)


@pytest.fixture(scope="session")
def tiny_sim_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated recording (``generate``): the default scenario at 4 frames, 160x120, seed 3."""
    from kinedepth_viz.sim.generate import generate
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    out = tmp_path_factory.mktemp("rec") / "tiny"
    scenario = with_overrides(default_scenario(), frames=4, seed=3, width=160, height=120)
    return generate(out, scenario, progress=False)
