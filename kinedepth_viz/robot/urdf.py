"""Locating and validating URDF files: the project's robot-config folder, the Panda of
``example-robot-data``, mesh-path resolution, and a strict parse with one-line errors."""

from __future__ import annotations

import importlib.metadata
import math
import os
from collections.abc import Callable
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


def package_root(urdf_path: Path) -> Path:
    """The folder a URDF's relative mesh paths may reach: the ROS package holding it (the nearest folder
    above it with a ``package.xml``), else the URDF's own folder."""
    for parent in urdf_path.parents:
        if (parent / "package.xml").is_file():
            return parent
    return urdf_path.parent


def mesh_resolver(urdf_path: Path, share_dir: Path | None) -> Callable[[str], tuple[Path, Path]]:
    """URDF mesh filename -> (file, the folder it must stay inside).

    ``package://PKG/rest`` -> ``share_dir/PKG/rest`` inside ``share_dir/PKG`` (or ``PKG`` searched upwards
    from the URDF, inside that folder; else ``rest`` beside the URDF); ``file://`` and other paths,
    relative to the URDF, inside ``package_root(urdf_path)``. The file is not looked at.
    """
    home = package_root(urdf_path)

    def resolve(fname: str) -> tuple[Path, Path]:
        if fname.startswith("package://"):
            rest = fname[len("package://") :]
            pkg, _, sub = rest.partition("/")
            if pkg not in ("", ".", ".."):
                if share_dir is not None and (share_dir / rest).is_file():
                    return share_dir / rest, share_dir / pkg
                for parent in urdf_path.parents:  # a ROS-style package folder above the URDF
                    if parent.name == pkg and (parent / sub).is_file():
                        return parent / sub, parent
            return urdf_path.parent / sub, home
        if fname.startswith("file://"):
            fname = fname[len("file://") :]
        p = Path(fname)
        return (p if p.is_absolute() else urdf_path.parent / p), home

    return resolve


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
    resolve = mesh_resolver(path, share)

    def handler(fname: str) -> str:  # yourdfpy's filename_handler
        return str(resolve(fname)[0])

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
    validate_numbers(path)
    for link in parsed.robot.links:
        for g in list(link.visuals) + list(link.collisions):
            if g.geometry is not None and g.geometry.mesh is not None:
                fname = g.geometry.mesh.filename
                mesh, root = resolve(fname)
                # before looking at the file: a URDF must not probe (or read) files outside its package
                if not mesh.resolve().is_relative_to(root.resolve()):
                    raise ValueError(
                        f"{path}: link {link.name!r} mesh {fname!r} leaves {root}; mesh paths stay inside "
                        "the URDF's folder or its package"
                    )
                if not mesh.is_file():
                    raise FileNotFoundError(f"{path}: link {link.name!r} mesh {fname!r} not found (looked at {mesh})")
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


# ----------------------------------------------------------------------------- numbers
def _numbers(el, attr: str, count: int | None, where: str) -> list[float] | None:
    """The numbers of attribute ``attr`` of element ``el`` (None if absent); ValueError unless finite."""
    text = el.get(attr)
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise ValueError(f"{where} {attr}: not numbers ({text!r})") from None
    if count is not None and len(values) != count:
        raise ValueError(f"{where} {attr}: expected {count} numbers, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{where} {attr}: not finite ({text!r})")
    return values


def validate_numbers(path: Path) -> None:
    """Every number of the URDF is finite, every joint axis has a direction, no joint limit is inverted,
    geometry sizes are positive: a NaN origin or a zero axis would make forward kinematics NaN.

    Raises:
        ValueError: "<urdf>: joint 'name': <element> <attribute>: <reason>" (or link), one line.
    """
    from lxml import etree

    parser = etree.XMLParser(resolve_entities=False, no_network=True)
    root = etree.parse(str(path), parser).getroot()
    for joint in root.iter("joint"):
        name, kind = joint.get("name"), joint.get("type")
        where = f"{path}: joint {name!r}"
        for el in joint.iterfind("origin"):
            _numbers(el, "xyz", 3, f"{where}: origin")
            _numbers(el, "rpy", 3, f"{where}: origin")
        for el in joint.iterfind("axis"):
            axis = _numbers(el, "xyz", 3, f"{where}: axis")
            if axis is not None and kind != "fixed" and math.hypot(*axis) < 1e-9:
                raise ValueError(f"{where}: axis xyz: zero vector ({el.get('xyz')!r}); a joint axis needs a direction")
        for el in joint.iterfind("limit"):
            lim = {a: _numbers(el, a, 1, f"{where}: limit") for a in ("lower", "upper", "effort", "velocity")}
            lo, hi = lim["lower"], lim["upper"]
            if kind in ("revolute", "prismatic") and lo is not None and hi is not None and lo[0] > hi[0]:
                raise ValueError(f"{where}: limit: lower {lo[0]:g} > upper {hi[0]:g} (inverted limits)")
        for el in joint.iterfind("mimic"):
            _numbers(el, "multiplier", 1, f"{where}: mimic")
            _numbers(el, "offset", 1, f"{where}: mimic")
    for link in root.iter("link"):
        where = f"{path}: link {link.get('name')!r}"
        for part in ("visual", "collision", "inertial"):
            for el in link.iterfind(f"{part}/origin"):
                _numbers(el, "xyz", 3, f"{where}: {part} origin")
                _numbers(el, "rpy", 3, f"{where}: {part} origin")
        for el in link.iterfind("inertial/mass"):
            mass = _numbers(el, "value", 1, f"{where}: inertial mass")
            if mass is not None and mass[0] < 0:
                raise ValueError(f"{where}: inertial mass value: negative ({mass[0]:g})")
        for geom in link.iterfind("*/geometry/*"):
            at = f"{where}: {geom.tag}"
            sizes = {"box": [("size", 3)], "cylinder": [("radius", 1), ("length", 1)], "sphere": [("radius", 1)]}
            for attr, count in sizes.get(geom.tag, []):
                v = _numbers(geom, attr, count, at)
                if v is not None and min(v) <= 0:
                    raise ValueError(f"{at} {attr}: must be > 0, got {geom.get(attr)!r}")
            if geom.tag == "mesh":
                scale = _numbers(geom, "scale", None, at)
                if scale is not None and (len(scale) not in (1, 3) or 0.0 in scale):
                    raise ValueError(f"{at} scale: expected 1 or 3 non-zero numbers, got {geom.get('scale')!r}")
