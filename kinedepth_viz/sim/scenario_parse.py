"""Scenario parsing: TOML text to a validated :class:`~kinedepth_viz.sim.scenario.Scenario`.

``Section`` reads the keys of one TOML table, checks each against its type and range and rejects
unknown keys; one ``_parse_*`` function per section builds its spec from it. Every problem raises
:class:`ScenarioError` with one line that names the file and the key, e.g.
``scenario.toml: camera.fx: must be > 0``. Used through ``scenario.py``, which re-exports
:func:`parse_scenario`.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np

from ..core.limits import MIN_SIM_IMAGE_SIDE_PX, LimitError, check_frame_count, check_image_size
from .mde_profiles import DEFAULT_PROFILE, PROFILE_NAMES, resolve_profile
from .mde_sim import MdeErrorParams, MdeParamError
from .scenario_room import parse_light, parse_room
from .scenario_section import Section
from .scenario_spec import (
    CAMERA_PRESETS,
    DEFAULT_CAMERA_PRESET,
    MATERIALS,
    OBJECT_KINDS,
    ROOM_PARTS,
    SIZE_LEN,
    SLIDE_PROFILES,
    TRAJECTORY_KINDS,
    CameraBump,
    CameraSpec,
    ObjectSlide,
    ObjectSpec,
    RobotSpec,
    Scenario,
    ScenarioError,
    TableSpec,
    TrajectorySpec,
)


def _parse_intrinsics(s: Section, d: CameraSpec) -> tuple[int, int, float, float, float, float]:
    """Explicit width/height and fx/fy/cx/cy or K (missing focal: the default's field of view)."""
    width = s.number("width", d.width, gt=0, integer=True)
    height = s.number("height", d.height, gt=0, integer=True)
    if "K" in s.data:
        if any(k in s.data for k in ("fx", "fy", "cx", "cy")):
            s.fail("K", "give either K or fx/fy/cx/cy, not both")
        s.used.add("K")
        K = s.data["K"]
        try:
            K = np.asarray(K, dtype=np.float64)
        except (TypeError, ValueError):
            s.fail("K", "must be a 3x3 list of numbers")
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            s.fail("K", f"must be a 3x3 list of finite numbers, got shape {K.shape}")
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            s.fail("K", "focal lengths K[0][0], K[1][1] must be > 0")
        if K[0, 1] != 0 or np.any(K[2] != (0, 0, 1)) or K[1, 0] != 0:
            s.fail("K", "must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        return width, height, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    fx = s.number("fx", d.fx * width / d.width, gt=0)
    fy = s.number("fy", fx, gt=0)
    cx = s.number("cx", (width - 1) / 2)
    cy = s.number("cy", (height - 1) / 2)
    return width, height, fx, fy, cx, cy


_INTRINSIC_KEYS = ("width", "height", "K", "fx", "fy", "cx", "cy")


def _parse_camera(s: Section) -> CameraSpec:
    d = CameraSpec()
    given = [k for k in _INTRINSIC_KEYS if k in s.data]
    if "preset" in s.data or not given:  # no intrinsics at all: the default preset
        name = s.string("preset", DEFAULT_CAMERA_PRESET, tuple(CAMERA_PRESETS))
        if given:
            s.fail(given[0], "give either preset or width/height/fx/fy/cx/cy (or K), not both")
        p = CAMERA_PRESETS[name]
        width, height, fx, fy, cx, cy = p.width, p.height, p.fx, p.fx, p.cx, p.cy
    else:
        width, height, fx, fy, cx, cy = _parse_intrinsics(s, d)
    eye = s.vector("eye", d.eye, 3)
    target = s.vector("target", d.target, 3)
    up = s.vector("up", d.up, 3)
    if np.linalg.norm(np.subtract(target, eye)) < 1e-6:
        s.fail("target", "must differ from eye")
    if np.linalg.norm(np.cross(np.subtract(target, eye), up)) < 1e-9:
        s.fail("up", "must not be parallel to the viewing direction")
    bump = _parse_bump(s.sub("bump")) if "bump" in s.data else None
    s.finish()
    return CameraSpec(
        width=width,
        height=height,
        fx=float(fx),
        fy=float(fy),
        cx=float(cx),
        cy=float(cy),
        eye=eye,
        target=target,
        up=up,
        bump=bump,
    )


def _parse_bump(s: Section) -> CameraBump:
    """``[camera.bump]``; that ``frame`` lies inside the recording is checked once ``frames`` is known."""
    bump = CameraBump(
        frame=s.number("frame", None, ge=0, integer=True),
        translation_m=s.vector("translation_m", (0.0, 0.0, 0.0), 3),  # type: ignore[arg-type]
        rotation_deg=s.vector("rotation_deg", (0.0, 0.0, 0.0), 3),  # type: ignore[arg-type]
        recalibrated=s.flag("recalibrated", False),
    )
    s.finish()
    return bump


_SLIDE_KEYS = ("slide_to", "slide_frames", "slide_yaw", "slide_profile")


def _parse_slide(s: Section) -> ObjectSlide | None:
    """The ``slide_*`` keys of one object (None: it does not slide); slide_to and slide_frames go together."""
    if not any(k in s.data for k in _SLIDE_KEYS):
        return None
    for key, other in (("slide_to", "slide_frames"), ("slide_frames", "slide_to")):
        if key not in s.data:
            given = next(k for k in _SLIDE_KEYS if k in s.data)
            s.fail(key, f"is required with {given} (a slide needs both {key} and {other})")
    start, end = s.vector("slide_frames", None, 2, ge=0, integer=True)
    if not start < end:
        s.fail("slide_frames", f"must be [start, end] with start < end, got [{start}, {end}]")
    return ObjectSlide(
        to=s.vector("slide_to", None, 3),  # type: ignore[arg-type]
        frames=(int(start), int(end)),
        yaw=s.number("slide_yaw", 0.0) if "slide_yaw" in s.data else None,
        profile=s.string("slide_profile", "min_jerk", SLIDE_PROFILES),  # type: ignore[arg-type]
    )


def _parse_table(s: Section) -> TableSpec:
    d = TableSpec()
    spec = TableSpec(
        size=s.vector("size", d.size, 3, gt=0),
        center_xy=s.vector("center_xy", d.center_xy, 2),
        top_z=s.number("top_z", d.top_z),
        texture=s.string("texture", d.texture, ("checker", "wood")),
        texture_scale_m=s.number("texture_scale_m", d.texture_scale_m, gt=0),
        color=s.vector("color", d.color, 3, ge=0, le=1),
        color2=s.vector("color2", d.color2, 3, ge=0, le=1),
    )
    s.finish()
    return spec


_RESERVED_NAMES = ("background", "table", *ROOM_PARTS)


def _parse_object(s: Section) -> ObjectSpec:
    name = s.string("name", None)
    if not name or name in _RESERVED_NAMES:
        s.fail("name", f"must be a non-empty name other than {', '.join(map(repr, _RESERVED_NAMES))}, got {name!r}")
    kind = s.string("kind", None, OBJECT_KINDS)
    size = s.vector("size", None, SIZE_LEN[kind], gt=0)
    if kind == "cup" and size[2] >= size[0]:
        s.fail("size", "cup wall must be thinner than its radius")
    spec = ObjectSpec(
        name=name,
        kind=kind,
        size=size,  # type: ignore[arg-type]
        position=s.vector("position", None, 3),  # type: ignore[arg-type]
        rpy=s.vector("rpy", (0.0, 0.0, 0.0), 3),  # type: ignore[arg-type]
        color=s.vector("color", (0.5, 0.5, 0.5), 3, ge=0, le=1),  # type: ignore[arg-type]
        material=s.string("material", "diffuse", MATERIALS),  # type: ignore[arg-type]
        slide=_parse_slide(s),
    )
    s.finish()
    return spec


def _parse_trajectory(s: Section) -> TrajectorySpec:
    d = TrajectorySpec()
    seg = s.vector("segment_s", d.segment_s, 2, gt=0)
    if seg[0] > seg[1]:
        s.fail("segment_s", "must be [min, max] with min <= max")
    spec = TrajectorySpec(
        kind=s.string("kind", d.kind, TRAJECTORY_KINDS),  # type: ignore[arg-type]
        segment_s=seg,  # type: ignore[arg-type]
        margin_px=s.number("margin_px", d.margin_px, ge=0),
        min_link_height_m=s.number("min_link_height_m", d.min_link_height_m),
        max_joint_speed=s.number("max_joint_speed", d.max_joint_speed, gt=0),
        pick_object=s.string("pick_object", d.pick_object),
        place_object=s.string("place_object", d.place_object),
        approach_height_m=s.number("approach_height_m", d.approach_height_m, gt=0),
    )
    s.finish()
    return spec


def _parse_mde(s: Section) -> MdeErrorParams:
    profile = s.string("profile", DEFAULT_PROFILE, PROFILE_NAMES)
    base = resolve_profile(profile)
    values = {}
    for field in dataclasses.fields(MdeErrorParams):
        if field.name in s.data:  # explicit keys override the profile's values
            default = getattr(base, field.name)
            values[field.name] = s.number(field.name, default, integer=isinstance(default, int))
    s.finish()
    try:
        return resolve_profile(profile, values)
    except MdeParamError as exc:  # MdeErrorParams validates its own ranges
        s.fail(exc.key, exc.reason)
        raise  # unreachable


def parse_scenario(text: str, *, source: str = "scenario.toml", path: Path | None = None) -> Scenario:
    """Parse and validate scenario TOML text.

    Args:
        text: the TOML text.
        source: name used in error messages (usually the file name).
        path: the file it came from, to resolve relative paths inside it.

    Raises:
        ScenarioError: one line, ``"<source>: <key>: <reason>"``.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: invalid TOML: {exc}") from None
    root = Section(data, "", source)
    camera = _parse_camera(root.sub("camera"))
    table = _parse_table(root.sub("table"))
    room = parse_room(root.sub("room"), table, camera)
    light = parse_light(root.sub("light"))
    root.used.add("objects")
    raw_objects = data.get("objects", [])
    if not isinstance(raw_objects, list):
        root.fail("objects", "must be an array of tables ([[objects]])")
    objects = tuple(_parse_object(Section(o, f"objects[{i}].", source)) for i, o in enumerate(raw_objects))
    names = [o.name for o in objects]
    for i, name in enumerate(names):
        if name in names[:i]:
            root.fail(f"objects[{i}].name", f"duplicate name {name!r}")
    rs = root.sub("robot")
    robot = RobotSpec(
        urdf=rs.string("urdf", ""),
        mesh_kind=rs.string("mesh_kind", RobotSpec().mesh_kind, ("collision", "visual")),  # type: ignore[arg-type]
        keypoints=rs.string("keypoints", ""),
    )
    rs.finish()
    trajectory = _parse_trajectory(root.sub("trajectory"))
    if trajectory.kind == "pick_place":
        for key in ("pick_object", "place_object"):
            if getattr(trajectory, key) not in names:
                root.fail(f"trajectory.{key}", f"no object named {getattr(trajectory, key)!r}")
    mde = _parse_mde(root.sub("mde"))
    scenario = Scenario(
        camera=camera,
        table=table,
        room=room,
        light=light,
        objects=objects,
        robot=robot,
        trajectory=trajectory,
        mde=mde,
        frames=root.number("frames", Scenario.frames, gt=0, integer=True),
        fps=root.number("fps", Scenario.fps, gt=0),
        seed=root.number("seed", Scenario.seed, ge=0, integer=True),
        source_path=path,
        text=text,
    )
    root.finish()
    check_scenario_size(scenario, source=source)
    if path is not None:  # a scenario file: a robot file it names is missing under its key, not later
        for key in ("urdf", "keypoints"):
            name = getattr(robot, key)
            if name and not scenario.resolve(name).exists():
                rs.fail(key, f"{scenario.resolve(name)} does not exist")
    check_scene_events(scenario, source=source)
    return scenario


def check_scenario_size(scenario: Scenario, *, source: str = "scenario") -> None:
    """The image size and frame count within ``core.limits`` (at least ``MIN_SIM_IMAGE_SIDE_PX`` a side):
    checked before anything is rendered or allocated.

    Raises:
        ScenarioError: one line, ``"<source>: <key>: <reason>"``.
    """
    c = scenario.camera
    try:
        check_image_size(c.width, c.height, "camera.width x camera.height", min_side=MIN_SIM_IMAGE_SIDE_PX)
        check_frame_count(scenario.frames, "frames")
    except LimitError as e:
        raise ScenarioError(f"{source}: {e}") from None


def _finite(values: tuple[float, ...] | float | None) -> bool:
    return values is None or bool(np.all(np.isfinite(np.asarray(values, dtype=np.float64))))


def check_scene_events(scenario: Scenario, *, source: str = "scenario") -> None:
    """Check the scene events of a scenario, read from a file or made in code (``sim.events``).

    The bump's frame lies in [0, frames) and its motion is finite; a slide has a finite target and
    yaw, 0 <= start < end, a known profile, and is not the pick_place trajectory's picked object.

    Raises:
        ScenarioError: one line, ``"<source>: <key>: <reason>"``.
    """
    s = Section({}, "", source)
    bump, n = scenario.camera.bump, scenario.frames
    if bump is not None:
        if isinstance(bump.frame, bool) or not isinstance(bump.frame, int) or not 0 <= bump.frame < n:
            s.fail("camera.bump.frame", f"must be an integer in [0, frames) = [0, {n}), got {bump.frame!r}")
        for key in ("translation_m", "rotation_deg"):
            if np.shape(getattr(bump, key)) != (3,) or not _finite(getattr(bump, key)):
                s.fail(f"camera.bump.{key}", f"must be 3 finite numbers, got {getattr(bump, key)!r}")
    picked = scenario.trajectory.pick_object if scenario.trajectory.kind == "pick_place" else None
    for i, obj in enumerate(scenario.objects):
        slide, at = obj.slide, f"objects[{i}]."
        if slide is None:
            continue
        if obj.name == picked:
            s.fail(f"{at}slide_to", f"{obj.name!r} is the pick_place trajectory's pick_object (it moves with the hand)")
        if np.shape(slide.to) != (3,) or not _finite(slide.to):
            s.fail(f"{at}slide_to", f"must be 3 finite numbers, got {slide.to!r}")
        start, end = slide.frames
        if not all(isinstance(f, int) and not isinstance(f, bool) for f in (start, end)) or not 0 <= start < end:
            s.fail(
                f"{at}slide_frames", f"must be [start, end], integers with 0 <= start < end, got {list(slide.frames)}"
            )
        if not _finite(slide.yaw):
            s.fail(f"{at}slide_yaw", f"must be finite, got {slide.yaw!r}")
        if slide.profile not in SLIDE_PROFILES:
            s.fail(
                f"{at}slide_profile", f"must be one of {', '.join(map(repr, SLIDE_PROFILES))}, got {slide.profile!r}"
            )
