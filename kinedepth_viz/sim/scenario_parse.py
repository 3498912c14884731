"""Scenario parsing: TOML text to a validated :class:`~kinedepth_viz.sim.scenario.Scenario`.

``_Section`` reads the keys of one TOML table, checks each against its type and range and rejects
unknown keys; one ``_parse_*`` function per section builds its spec from it. Every problem raises
:class:`ScenarioError` with one line that names the file and the key, e.g.
``scenario.toml: camera.fx: must be > 0``. Used through ``scenario.py``, which re-exports
:func:`parse_scenario`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .mde_profiles import DEFAULT_PROFILE, PROFILE_NAMES, resolve_profile
from .mde_sim import MdeErrorParams, MdeParamError
from .scenario_spec import (
    CAMERA_PRESETS,
    DEFAULT_CAMERA_PRESET,
    FLOOR_TEXTURES,
    MATERIALS,
    OBJECT_KINDS,
    ROOM_PARTS,
    SIZE_LEN,
    TRAJECTORY_KINDS,
    WALL_TEXTURES,
    CameraSpec,
    LightSpec,
    ObjectSpec,
    RobotSpec,
    RoomSpec,
    Scenario,
    ScenarioError,
    TableSpec,
    TrajectorySpec,
)


class _Section:
    """Reads keys of one TOML table, checks them and remembers which were used."""

    def __init__(self, data: Any, prefix: str, source: str) -> None:
        self.prefix, self.source = prefix, source
        if not isinstance(data, dict):
            self.fail("", "must be a table")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def fail(self, key: str, reason: str) -> None:
        raise ScenarioError(f"{self.source}: {self.prefix}{key}: {reason}")

    def sub(self, key: str) -> _Section:
        self.used.add(key)
        return _Section(self.data.get(key, {}), f"{self.prefix}{key}.", self.source)

    def number(self, key: str, default: float, *, gt: float | None = None, ge: float | None = None,
               le: float | None = None, integer: bool = False) -> Any:
        self.used.add(key)
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {value!r}")
        if integer and not isinstance(value, int):
            self.fail(key, f"must be an integer, got {value!r}")
        if not math.isfinite(value):
            self.fail(key, "must be finite")
        if gt is not None and not value > gt:
            self.fail(key, f"must be > {gt:g}")
        if ge is not None and not value >= ge:
            self.fail(key, f"must be >= {ge:g}")
        if le is not None and not value <= le:
            self.fail(key, f"must be <= {le:g}")
        return int(value) if integer else float(value)

    def vector(self, key: str, default: tuple[float, ...] | None, length: int | None, *,
               gt: float | None = None, ge: float | None = None, le: float | None = None) -> tuple[float, ...]:
        self.used.add(key)
        if key not in self.data and default is None:
            self.fail(key, "is required")
        value = self.data.get(key, default)
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            self.fail(key, f"must be a list of numbers, got {value!r}")
        if length is not None and len(value) != length:
            self.fail(key, f"must have {length} numbers, got {len(value)}")
        for v in value:
            if not math.isfinite(v):
                self.fail(key, "must be finite")
            if gt is not None and not v > gt:
                self.fail(key, f"every entry must be > {gt:g}")
            if ge is not None and not v >= ge:
                self.fail(key, f"every entry must be >= {ge:g}")
            if le is not None and not v <= le:
                self.fail(key, f"every entry must be <= {le:g}")
        return tuple(float(v) for v in value)

    def string(self, key: str, default: str | None, choices: tuple[str, ...] | None = None) -> str:
        self.used.add(key)
        if key not in self.data and default is None:
            self.fail(key, "is required")
        value = self.data.get(key, default)
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            self.fail(key, f"must be one of {', '.join(repr(c) for c in choices)}, got {value!r}")
        return value

    def flag(self, key: str, default: bool) -> bool:
        self.used.add(key)
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(unknown[0], "unknown key")


def _parse_intrinsics(s: _Section, d: CameraSpec) -> tuple[int, int, float, float, float, float]:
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


MAX_ROOM_REACH_M = 6.5
"""Largest camera-to-corner distance of a room (recordings store depth in 0.1 mm units, <= 6.5535 m)."""

_INTRINSIC_KEYS = ("width", "height", "K", "fx", "fy", "cx", "cy")


def _parse_camera(s: _Section) -> CameraSpec:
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
    s.finish()
    return CameraSpec(width=width, height=height, fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy),
                      eye=eye, target=target, up=up)


def _parse_table(s: _Section) -> TableSpec:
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


def _parse_room(s: _Section, table: TableSpec, camera: CameraSpec) -> RoomSpec:
    """The room; its box must hold the table and the camera (errors name the wall's key)."""
    d = RoomSpec()
    spec = RoomSpec(
        enabled=s.flag("enabled", d.enabled),
        floor_z=s.number("floor_z", d.floor_z),
        ceiling_z=s.number("ceiling_z", d.ceiling_z),
        back_wall_x=s.number("back_wall_x", d.back_wall_x),
        front_wall_x=s.number("front_wall_x", d.front_wall_x),
        side_walls_y=s.vector("side_walls_y", d.side_walls_y, 2),  # type: ignore[arg-type]
        floor_texture=s.string("floor_texture", d.floor_texture, FLOOR_TEXTURES),  # type: ignore[arg-type]
        floor_texture_scale_m=s.number("floor_texture_scale_m", d.floor_texture_scale_m, gt=0),
        floor_color=s.vector("floor_color", d.floor_color, 3, ge=0, le=1),  # type: ignore[arg-type]
        floor_color2=s.vector("floor_color2", d.floor_color2, 3, ge=0, le=1),  # type: ignore[arg-type]
        wall_texture=s.string("wall_texture", d.wall_texture, WALL_TEXTURES),  # type: ignore[arg-type]
        wall_color=s.vector("wall_color", d.wall_color, 3, ge=0, le=1),  # type: ignore[arg-type]
        table_legs=s.flag("table_legs", d.table_legs),
    )
    s.finish()
    if not spec.enabled:
        return spec
    underside = table.top_z - table.size[2]
    tx = (table.center_xy[0] - 0.5 * table.size[0], table.center_xy[0] + 0.5 * table.size[0])
    ty = (table.center_xy[1] - 0.5 * table.size[1], table.center_xy[1] + 0.5 * table.size[1])
    ex, ey, ez = camera.eye
    if not spec.floor_z < underside:
        s.fail("floor_z", f"must be below the table's underside (z = {underside:g})")
    if not spec.ceiling_z > max(ez, table.top_z):
        s.fail("ceiling_z", f"must be above the camera and the table (z > {max(ez, table.top_z):g})")
    if not spec.back_wall_x < min(tx[0], ex):
        s.fail("back_wall_x", f"must lie behind the table and the camera (x < {min(tx[0], ex):g})")
    if not spec.front_wall_x > max(tx[1], ex):
        s.fail("front_wall_x", f"must lie beyond the table and the camera (x > {max(tx[1], ex):g})")
    lo, hi = spec.side_walls_y
    if not (lo < min(ty[0], ey) and hi > max(ty[1], ey)):
        s.fail("side_walls_y", f"must be [right, left] with right < {min(ty[0], ey):g} and left > "
                               f"{max(ty[1], ey):g} (the table and the camera inside)")
    # the farthest corner bounds every depth the camera can see; recordings store up to 6.5535 m
    reach = {"back_wall_x": ex - spec.back_wall_x, "front_wall_x": spec.front_wall_x - ex,
             "side_walls_y": max(ey - lo, hi - ey), "floor_z": ez - spec.floor_z, "ceiling_z": spec.ceiling_z - ez}
    far = math.sqrt(max(reach["back_wall_x"], reach["front_wall_x"]) ** 2 + reach["side_walls_y"] ** 2
                    + max(reach["floor_z"], reach["ceiling_z"]) ** 2)
    if far > MAX_ROOM_REACH_M:
        key = max(reach, key=reach.__getitem__)
        s.fail(key, f"the room's farthest corner is {far:.2f} m from the camera; ground-truth depth is "
                    f"stored up to {MAX_ROOM_REACH_M:g} m (0.1 mm units): bring the walls closer")
    return spec


def _parse_light(s: _Section) -> LightSpec:
    d = LightSpec()
    spec = LightSpec(
        position=s.vector("position", d.position, 3),  # type: ignore[arg-type]
        ambient=s.number("ambient", d.ambient, ge=0, le=0.95),
    )
    s.finish()
    return spec


_RESERVED_NAMES = ("background", "table", *ROOM_PARTS)


def _parse_object(s: _Section) -> ObjectSpec:
    name = s.string("name", None)
    if not name or name in _RESERVED_NAMES:
        s.fail("name", f"must be a non-empty name other than {', '.join(map(repr, _RESERVED_NAMES))}, got {name!r}")
    kind = s.string("kind", None, OBJECT_KINDS)
    size = s.vector("size", None, SIZE_LEN[kind], gt=0)
    if kind == "cup" and size[2] >= size[0]:
        s.fail("size", "cup wall must be thinner than its radius")
    spec = ObjectSpec(
        name=name, kind=kind, size=size,  # type: ignore[arg-type]
        position=s.vector("position", None, 3),  # type: ignore[arg-type]
        rpy=s.vector("rpy", (0.0, 0.0, 0.0), 3),  # type: ignore[arg-type]
        color=s.vector("color", (0.5, 0.5, 0.5), 3, ge=0, le=1),  # type: ignore[arg-type]
        material=s.string("material", "diffuse", MATERIALS),  # type: ignore[arg-type]
    )
    s.finish()
    return spec


def _parse_trajectory(s: _Section) -> TrajectorySpec:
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


def _parse_mde(s: _Section) -> MdeErrorParams:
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
    root = _Section(data, "", source)
    camera = _parse_camera(root.sub("camera"))
    table = _parse_table(root.sub("table"))
    room = _parse_room(root.sub("room"), table, camera)
    light = _parse_light(root.sub("light"))
    root.used.add("objects")
    raw_objects = data.get("objects", [])
    if not isinstance(raw_objects, list):
        root.fail("objects", "must be an array of tables ([[objects]])")
    objects = tuple(_parse_object(_Section(o, f"objects[{i}].", source)) for i, o in enumerate(raw_objects))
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
        camera=camera, table=table, room=room, light=light, objects=objects, robot=robot,
        trajectory=trajectory, mde=mde,
        frames=root.number("frames", Scenario.frames, gt=0, integer=True),
        fps=root.number("fps", Scenario.fps, gt=0),
        seed=root.number("seed", Scenario.seed, ge=0, integer=True),
        source_path=path, text=text,
    )
    root.finish()
    return scenario
