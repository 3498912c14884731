"""RobotModel: FK against yourdfpy (a second library), mimic joints, meshes, specs, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from support import TEST_ARM_URDF

from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, KeypointSpec, load_keypoint_spec
from kinedepth_viz.robot.model import PANDA_HOME_Q, RobotModel

# ``panda`` and ``arm`` (read-only, shared) come from tests/conftest.py.


@pytest.fixture(scope="module")
def own_panda() -> RobotModel:
    """This module's own Panda: ``_yourdfpy_fk`` moves its yourdfpy scene graph (``update_cfg``)."""
    return RobotModel.load()


@pytest.fixture(scope="module")
def own_arm() -> RobotModel:
    """This module's own test arm, for the same reason."""
    return RobotModel.load(TEST_ARM_URDF)


def _yourdfpy_fk(robot: RobotModel, q: np.ndarray) -> dict[str, np.ndarray]:
    robot.urdf.update_cfg(q)
    return {name: robot.urdf.get_transform(name) for name in robot.link_names}


def test_panda_joints_and_frames(panda: RobotModel) -> None:
    assert panda.actuated_joint_names == tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1",)
    lim = panda.joint_limits
    assert lim.shape == (8, 2)
    np.testing.assert_allclose(lim[3], [-3.0718, -0.0698])
    np.testing.assert_allclose(lim[7], [0.0, 0.04])
    for frame in ("panda_link8", "panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"):
        assert frame in panda.link_names
    np.testing.assert_array_equal(panda.home_q, PANDA_HOME_Q)
    assert np.all((panda.home_q >= lim[:, 0]) & (panda.home_q <= lim[:, 1]))
    assert panda.urdf.scene is not None and panda.urdf_path.is_file()


@pytest.mark.parametrize("which", ["panda", "arm"])
def test_fk_matches_yourdfpy(which: str, own_panda: RobotModel, own_arm: RobotModel) -> None:
    robot = own_panda if which == "panda" else own_arm
    qs = robot.random_configuration(np.random.default_rng(0), 20)
    batch = robot.fk(qs)
    for b, q in enumerate(qs):
        ref = _yourdfpy_fk(robot, q)
        single = robot.fk(q)
        assert set(single) == set(robot.link_names)
        for name in robot.link_names:
            assert single[name].shape == (4, 4) and batch[name].shape == (20, 4, 4)
            np.testing.assert_allclose(single[name], ref[name], atol=1e-6, err_msg=name)
            np.testing.assert_allclose(batch[name][b], single[name], atol=1e-12)


def test_panda_mimic_finger(panda: RobotModel) -> None:
    q = panda.home_q.copy()
    q[7] = 0.03
    T = panda.fk(q)
    # both fingers slide 0.03 m from the hand's centre along ±y of the hand, 0.0584 m out along z
    left = np.linalg.inv(T["panda_hand"]) @ T["panda_leftfinger"]
    right = np.linalg.inv(T["panda_hand"]) @ T["panda_rightfinger"]
    np.testing.assert_allclose(left[:3, 3], [0.0, 0.03, 0.0584], atol=1e-6)
    np.testing.assert_allclose(right[:3, 3], [0.0, -0.03, 0.0584], atol=1e-6)


def test_arm_mimic_multiplier_offset(own_arm: RobotModel) -> None:
    assert own_arm.actuated_joint_names == ("joint1", "joint2", "joint3", "finger_joint")
    q = np.array([0.3, -0.4, 0.5, 0.02])
    T = own_arm.fk(q)
    rel = np.linalg.inv(T["tool"]) @ T["finger_right"]
    # finger_joint_mimic = -1 * 0.02 + 0.005 = -0.015 along +y
    np.testing.assert_allclose(rel[:3, 3], [0.0, -0.015, 0.02], atol=1e-6)
    np.testing.assert_allclose(T["finger_right"], _yourdfpy_fk(own_arm, q)["finger_right"], atol=1e-6)


def test_q_validation(panda: RobotModel) -> None:
    q = panda.home_q.copy()
    q[2] = np.nan
    with pytest.raises(ValueError, match="NaN at joint panda_joint3"):
        panda.fk(q)
    with pytest.raises(ValueError, match="inf at joint panda_joint1"):
        panda.fk(np.r_[np.inf, panda.home_q[1:]])
    with pytest.raises(ValueError, match="shape"):
        panda.fk(np.zeros(7))
    with pytest.raises(ValueError, match="shape"):
        panda.fk(np.zeros((2, 3, 8)))


def test_random_and_clip(panda: RobotModel) -> None:
    lim = panda.joint_limits
    qs = panda.random_configuration(np.random.default_rng(3), 500, margin=0.1)
    pad = 0.1 * (lim[:, 1] - lim[:, 0])
    assert np.all(qs >= lim[:, 0] + pad) and np.all(qs <= lim[:, 1] - pad)
    assert panda.random_configuration(np.random.default_rng(3)).shape == (8,)
    clipped = panda.clip_to_limits(np.full(8, 10.0))
    np.testing.assert_array_equal(clipped, lim[:, 1])


def test_link_meshes_in_link_frame(arm: RobotModel, panda: RobotModel) -> None:
    meshes = arm.link_meshes()
    assert set(meshes) == {"base_link", "link1", "link2", "link3", "tool", "finger_left", "finger_right"}
    np.testing.assert_allclose(meshes["link1"].bounds, [[-0.04, -0.04, 0.0], [0.04, 0.04, 0.3]], atol=1e-9)
    np.testing.assert_allclose(meshes["base_link"].bounds, [[-0.15, -0.15, 0.0], [0.15, 0.15, 0.1]], atol=1e-9)
    assert arm.link_meshes() is meshes  # cached
    pm = panda.link_meshes()
    assert "panda_hand" in pm and "panda_hand_tcp" not in pm
    assert sum(len(m.faces) for m in pm.values()) == 2396  # collision meshes incl. finger boxes
    # the finger boxes sit at their collision origins: the rubber tip reaches z = 45.25e-3 + 18.5e-3 / 2
    assert pm["panda_leftfinger"].bounds[1, 2] == pytest.approx(45.25e-3 + 18.5e-3 / 2, abs=1e-6)


def test_keypoint_spec_and_positions(panda: RobotModel) -> None:
    spec = load_keypoint_spec(DEFAULT_KEYPOINT_SPEC, link_names=panda.link_names)
    assert [s.link for s in spec] == [
        "panda_link0",
        "panda_link2",
        "panda_link3",
        "panda_link4",
        "panda_link6",
        "panda_link7",
        "panda_hand",
    ]
    q = panda.random_configuration(np.random.default_rng(1), 4)
    p = panda.keypoint_positions(q, spec)
    assert p.shape == (4, 7, 3)
    T = panda.fk(q[2])
    np.testing.assert_allclose(p[2, 3], T["panda_link4"][:3, 3], atol=1e-12)
    off = (KeypointSpec("tip", "panda_hand", np.array([0.0, 0.0, 0.1034])),)
    np.testing.assert_allclose(
        panda.keypoint_positions(q[0], off)[0], panda.fk(q[0])["panda_hand_tcp"][:3, 3], atol=1e-6
    )


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ('[[keypoint]]\nlink = "panda_link0"\n', "missing or non-string field 'name'"),
        ('[[keypoint]]\nname = "a"\nlink = "nope"\n', "unknown link 'nope'"),
        ('[[keypoint]]\nname = "a"\nlink = "panda_hand"\noffset_m = [0, "x", 0]\n', "offset_m must be a list of 3"),
        ('[[keypoint]]\nname = "a"\nlink = "panda_hand"\noffset_m = [0, 0]\n', "offset_m must be a list of 3"),
        ('[[keypoint]\nname = "a"\n', "not valid TOML"),
        ("title = 'x'\n", "at least one"),
        ('[[keypoint]]\nname = "a"\nlink = "panda_hand"\n[[keypoint]]\nname = "a"\nlink = "panda_hand"\n', "duplicate"),
    ],
)
def test_malformed_keypoint_spec(tmp_path: Path, panda: RobotModel, body: str, match: str) -> None:
    f = tmp_path / "kp.toml"
    f.write_text(body)
    with pytest.raises(ValueError, match=match):
        load_keypoint_spec(f, link_names=panda.link_names)


def test_missing_keypoint_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_keypoint_spec(tmp_path / "none.toml")


_GOOD_LINKS = '<link name="a"/><link name="b"/>'


@pytest.mark.parametrize(
    ("text", "exc", "match"),
    [
        ("<robot name='x'><link name='a'>", ValueError, "not valid XML"),
        ("this is not xml", ValueError, "not valid XML"),
        (
            f"<robot name='x'>{_GOOD_LINKS}<joint name='j' type='fixed'><parent link='a'/><child link='c'/></joint></robot>",
            ValueError,
            "child link 'c' is not defined",
        ),
        (f"<robot name='x'>{_GOOD_LINKS}</robot>", ValueError, "exactly one root"),
        (
            "<robot name='x'><link name='a'><visual><geometry><mesh filename='missing.stl'/></geometry></visual></link></robot>",
            FileNotFoundError,
            "mesh 'missing.stl' not found",
        ),
        (
            "<robot name='x'><link name='a'><collision><geometry>"
            "<mesh filename='package://nopkg/m.stl'/></geometry></collision></link></robot>",
            FileNotFoundError,
            "not found",
        ),
    ],
)
def test_malformed_urdf(tmp_path: Path, text: str, exc: type, match: str) -> None:
    f = tmp_path / "bad.urdf"
    f.write_text(text)
    with pytest.raises(exc, match=match):
        RobotModel.load(f)


def test_missing_urdf(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        RobotModel.load(tmp_path / "none.urdf")
    with pytest.raises(ValueError, match="mesh_kind"):
        RobotModel.load(TEST_ARM_URDF, mesh_kind="shiny")  # type: ignore[arg-type]


def test_relative_mesh_path(tmp_path: Path, arm: RobotModel) -> None:
    """A URDF next to its own mesh file (relative path) loads, and the mesh lands in the link."""
    arm.link_meshes()["link1"].export(tmp_path / "l1.stl")
    (tmp_path / "r.urdf").write_text(
        "<robot name='r'><link name='a'><collision><origin xyz='0 0 1'/><geometry><mesh filename='l1.stl' scale='2 2 2'/>"
        "</geometry></collision></link></robot>"
    )
    r = RobotModel.load(tmp_path / "r.urdf")
    np.testing.assert_allclose(r.link_meshes()["a"].bounds, [[-0.08, -0.08, 1.0], [0.08, 0.08, 1.6]], atol=1e-6)
    assert r.num_joints == 0
