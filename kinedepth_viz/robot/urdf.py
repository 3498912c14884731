"""Locating and validating URDF files: the project's robot-config folder, the Panda of
``example-robot-data``, mesh-path resolution, and a strict parse with one-line errors."""

from __future__ import annotations

import importlib.metadata
import os
from pathlib import Path

import yourdfpy

PANDA = "panda"
"""The robot name that stands for the Franka Panda of ``example-robot-data`` (elsewhere: a URDF path)."""


def config_dir() -> Path:
    """The robot-config folder: ``urdf/`` of a source checkout, or ``kinedepth_viz/urdf/`` in a wheel."""
    package = Path(__file__).resolve().parents[1]
    return package / "urdf" if (package / "urdf").is_dir() else package.parent / "urdf"


PANDA_RELATIVE = "robots/panda_description/urdf/panda.urdf"


def erd_share_dir() -> Path:
    """The ``share/`` folder of the installed ``example-robot-data`` distribution."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as e:
        raise FileNotFoundError(
            "the Panda needs the PyPI package example-robot-data (pip install example-robot-data)"
        ) from e
    for f in dist.files or ():
        s = str(f).replace(os.sep, "/")
        if s.endswith("example-robot-data/" + PANDA_RELATIVE):
            urdf = Path(dist.locate_file(f))
            # .../share/example-robot-data/robots/panda_description/urdf/panda.urdf -> .../share
            return urdf.parents[4]
    raise FileNotFoundError("example-robot-data is installed but ships no panda_description/urdf/panda.urdf")


def make_filename_handler(urdf_path: Path, share_dir: Path | None):
    """Map URDF mesh filenames to files: ``package://PKG/rest`` -> ``share_dir/PKG/rest`` (or
    ``PKG`` searched upwards from the URDF), ``file://`` and relative paths -> relative to the URDF."""

    def handler(fname: str) -> str:
        if fname.startswith("package://"):
            rest = fname[len("package://") :]
            if share_dir is not None and (share_dir / rest).is_file():
                return str(share_dir / rest)
            pkg, _, sub = rest.partition("/")
            for parent in urdf_path.parents:  # a ROS-style package folder above the URDF
                if parent.name == pkg and (parent / sub).is_file():
                    return str(parent / sub)
            return str(urdf_path.parent / sub)
        if fname.startswith("file://"):
            fname = fname[len("file://") :]
        p = Path(fname)
        return str(p if p.is_absolute() else urdf_path.parent / p)

    return handler


def load_urdf(urdf_path: str | Path | None = None) -> tuple[yourdfpy.URDF, Path]:
    """Parse and check a URDF (None: the Franka Panda from ``example-robot-data``), meshes loaded.

    Returns:
        the yourdfpy model (visual and collision scene graphs built) and the URDF's absolute path.

    Raises:
        FileNotFoundError: the URDF or one of its meshes does not exist.
        ValueError: the file is not a valid URDF.
    """
    share = None
    if urdf_path is None:
        share = erd_share_dir()
        path = share / "example-robot-data" / PANDA_RELATIVE
    else:
        path = Path(urdf_path).expanduser().resolve()
    if not path.is_file():
        raise FileNotFoundError(f"URDF {path} does not exist")
    handler = make_filename_handler(path, share)
    try:  # strict first: yourdfpy silently "recovers" broken XML, which pytorch-kinematics then rejects
        from lxml import etree

        etree.parse(str(path))
    except etree.XMLSyntaxError as e:
        raise ValueError(f"{path}: not valid XML ({e})") from None
    try:
        parsed = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False, filename_handler=handler)
    except Exception as e:  # lxml / yourdfpy raise many types; the user needs one clear line
        raise ValueError(f"{path}: not a valid URDF ({type(e).__name__}: {e})") from None
    validate_structure(parsed.robot, path)
    for link in parsed.robot.links:
        for g in list(link.visuals) + list(link.collisions):
            if g.geometry is not None and g.geometry.mesh is not None:
                resolved = handler(g.geometry.mesh.filename)
                if not os.path.isfile(resolved):
                    raise FileNotFoundError(
                        f"{path}: link {link.name!r} mesh {g.geometry.mesh.filename!r} not found (looked at {resolved})"
                    )
    urdf = yourdfpy.URDF(
        robot=parsed.robot,
        build_scene_graph=True,
        load_meshes=True,
        build_collision_scene_graph=True,
        load_collision_meshes=True,
        filename_handler=handler,
    )
    return urdf, path


def validate_structure(robot: yourdfpy.Robot, path: Path) -> None:
    """A URDF must be a tree of named links joined by joints that name existing links."""
    names = [link.name for link in robot.links]
    if not names:
        raise ValueError(f"{path}: URDF has no <link>")
    if any(not n for n in names):
        raise ValueError(f"{path}: a <link> has no name")
    known = set(names)
    children = set()
    for j in robot.joints:
        if not j.name:
            raise ValueError(f"{path}: a <joint> has no name")
        for role, ln in (("parent", j.parent), ("child", j.child)):
            if ln not in known:
                raise ValueError(f"{path}: joint {j.name!r} {role} link {ln!r} is not defined")
        if j.type not in ("revolute", "continuous", "prismatic", "fixed", "floating", "planar"):
            raise ValueError(f"{path}: joint {j.name!r} has invalid type {j.type!r}")
        if j.type in ("floating", "planar"):
            raise ValueError(f"{path}: joint {j.name!r}: {j.type} joints are not supported")
        children.add(j.child)
    roots = known - children
    if len(roots) != 1:
        raise ValueError(f"{path}: URDF must have exactly one root link, found {sorted(roots)}")
