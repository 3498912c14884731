"""URDF mesh paths cannot leave the URDF's folder or its package (issue 17, item 2).

The file outside is a valid mesh, so a path that escaped would load without complaint: the refusal is
about where the file is, found before it is opened (and before it is even looked for).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from kinedepth_viz.robot.model import RobotModel


def _urdf(path: Path, filename: str, *, kind: str = "collision") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        f"<robot name='r'><link name='base'><{kind}><geometry><mesh filename='{filename}'/></geometry></{kind}>"
        "</link></robot>"
    )
    return path


@pytest.fixture
def layout(tmp_path: Path, arm: RobotModel) -> Path:
    """``tmp/outside.stl`` (a valid mesh) beside ``tmp/pkg/`` (a ROS package: package.xml, urdf/, meshes/)."""
    mesh = arm.link_meshes()["link1"]
    mesh.export(tmp_path / "outside.stl")
    (tmp_path / "pkg" / "meshes").mkdir(parents=True)
    (tmp_path / "pkg" / "package.xml").write_text("<package><name>pkg</name></package>")
    mesh.export(tmp_path / "pkg" / "meshes" / "m.stl")
    (tmp_path / "loose").mkdir()  # a URDF folder outside any package
    mesh.export(tmp_path / "loose" / "m.stl")
    return tmp_path


@pytest.mark.parametrize(
    ("where", "filename"),
    [
        ("pkg/urdf/r.urdf", "../../outside.stl"),  # relative, out of the package
        ("pkg/urdf/r.urdf", "../../../../../../../../etc/passwd"),  # the case
        ("pkg/urdf/r.urdf", "{tmp}/outside.stl"),  # absolute, outside
        ("pkg/urdf/r.urdf", "file://{tmp}/outside.stl"),
        ("pkg/urdf/r.urdf", "/etc/passwd"),
        ("pkg/urdf/r.urdf", "package://pkg/../outside.stl"),  # the package found above, then left
        ("pkg/urdf/r.urdf", "package://pkg/meshes/../../outside.stl"),
        ("loose/r.urdf", "../outside.stl"),  # no package: the URDF's folder is the limit
        ("loose/r.urdf", "link_out.stl"),  # a link inside the folder to a file outside
    ],
)
@pytest.mark.parametrize("kind", ["collision", "visual"])
def test_mesh_path_leaving_the_package_is_refused(where: str, filename: str, kind: str, layout: Path) -> None:
    (layout / "loose" / "link_out.stl").symlink_to(layout / "outside.stl")
    filename = filename.format(tmp=layout)
    urdf = _urdf(layout / where, filename, kind=kind)
    with pytest.raises(ValueError) as exc:
        RobotModel.load(urdf)
    msg = str(exc.value)
    assert msg.startswith(f"{urdf}: link 'base' mesh {filename!r} leaves ") and "\n" not in msg
    assert "mesh paths stay inside the URDF's folder or its package" in msg


@pytest.mark.parametrize(
    ("where", "filename"),
    [
        ("pkg/urdf/r.urdf", "../meshes/m.stl"),  # the usual ROS layout, relative
        ("pkg/urdf/r.urdf", "package://pkg/meshes/m.stl"),
        ("pkg/urdf/r.urdf", "{tmp}/pkg/meshes/m.stl"),  # absolute, inside
        ("pkg/m.urdf", "meshes/m.stl"),
        ("loose/r.urdf", "m.stl"),
        ("loose/r.urdf", "./m.stl"),
    ],
)
def test_mesh_paths_inside_the_package_load(where: str, filename: str, layout: Path) -> None:
    urdf = _urdf(layout / where, filename.format(tmp=layout))
    assert set(RobotModel.load(urdf).link_meshes()) == {"base"}


def test_the_bundled_panda_still_loads_its_meshes(panda: RobotModel) -> None:
    """example-robot-data's ``package://example-robot-data/...`` meshes resolve inside that package."""
    visual = RobotModel.load(mesh_kind="visual")
    assert len(panda.link_meshes()) == len(visual.link_meshes()) >= 10
    assert all(m.faces.shape[0] > 0 for m in visual.link_meshes().values())
