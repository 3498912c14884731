"""URDF numbers an adversary can write: each refused in one line naming the URDF, the joint or link and
the attribute, before forward kinematics could return NaN. The intact test arm still loads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from support import TEST_ARM_URDF

from kinedepth_viz.robot.model import RobotModel

ARM = TEST_ARM_URDF.read_text()


@pytest.mark.parametrize(
    "case, old, new, where",
    [
        (
            "origin xyz NaN",
            '<origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>',
            '<origin xyz="nan 0 0.3"/><axis xyz="0 1 0"/>',
            "joint 'joint2': origin xyz: not finite ('nan 0 0.3')",
        ),
        (
            "origin rpy infinite",
            '<origin xyz="0 0 0.3" rpy="0 0 0.3"/>',
            '<origin xyz="0 0 0.3" rpy="0 inf 0.3"/>',
            "joint 'joint3': origin rpy: not finite ('0 inf 0.3')",
        ),
        (
            "axis zero",
            '<origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>',
            '<origin xyz="0 0 0.1"/><axis xyz="0 0 0"/>',
            "joint 'joint1': axis xyz: zero vector ('0 0 0')",
        ),
        (
            "axis NaN",
            '<origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>',
            '<origin xyz="0 0 0.1"/><axis xyz="0 nan 1"/>',
            "joint 'joint1': axis xyz: not finite ('0 nan 1')",
        ),
        (
            "inverted limits",
            'lower="-2.0" upper="2.0"',
            'lower="2.0" upper="-2.0"',
            "joint 'joint2': limit: lower 2 > upper -2 (inverted limits)",
        ),
        (
            "limit NaN",
            'lower="-2.6" upper="2.6"',
            'lower="-2.6" upper="nan"',
            "joint 'joint3': limit upper: not finite ('nan')",
        ),
        (
            "link origin NaN",
            '<visual><origin xyz="0 0 0.15"/><geometry><box size="0.08 0.08 0.3"/>',
            '<visual><origin xyz="0 0 nan"/><geometry><box size="0.08 0.08 0.3"/>',
            "link 'link1': visual origin xyz: not finite ('0 0 nan')",
        ),
        (
            "box size negative",
            '<visual><origin xyz="0 0 0.15"/><geometry><box size="0.08 0.08 0.3"/>',
            '<visual><origin xyz="0 0 0.15"/><geometry><box size="0.08 -0.08 0.3"/>',
            "link 'link1': box size: must be > 0, got '0.08 -0.08 0.3'",
        ),
        (
            "sphere radius 0",
            '<visual><geometry><sphere radius="0.03"/>',
            '<visual><geometry><sphere radius="0"/>',
            "link 'tool': sphere radius: must be > 0, got '0'",
        ),
    ],
)
def test_bad_urdf_numbers_are_refused_in_one_line(case, old, new, where, tmp_path):
    assert ARM.count(old) == 1, "the test arm changed"
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(ARM.replace(old, new))
    with pytest.raises(ValueError) as e:
        RobotModel.load(urdf)
    msg = str(e.value)
    assert msg == f"{urdf.resolve()}: {where}" or msg.startswith(f"{urdf.resolve()}: {where}"), msg
    assert "\n" not in msg


def test_the_intact_arm_loads_and_its_fk_is_finite(arm):
    poses = arm.fk(arm.home_q)
    assert all(np.all(np.isfinite(T)) for T in poses.values())
    assert Path(arm.urdf_path) == TEST_ARM_URDF.resolve()
