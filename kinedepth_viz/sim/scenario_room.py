"""The ``[room]`` and ``[light]`` sections of a scenario file (the rest: ``scenario_parse``)."""

from __future__ import annotations

import math

from .scenario_section import Section
from .scenario_spec import FLOOR_TEXTURES, WALL_TEXTURES, CameraSpec, LightSpec, RoomSpec, TableSpec

MAX_ROOM_REACH_M = 6.5
"""Largest camera-to-corner distance of a room (recordings store depth in 0.1 mm units, <= 6.5535 m)."""


def parse_room(s: Section, table: TableSpec, camera: CameraSpec) -> RoomSpec:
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
        s.fail(
            "side_walls_y",
            f"must be [right, left] with right < {min(ty[0], ey):g} and left > "
            f"{max(ty[1], ey):g} (the table and the camera inside)",
        )
    # the farthest corner bounds every depth the camera can see; recordings store up to 6.5535 m
    reach = {
        "back_wall_x": ex - spec.back_wall_x,
        "front_wall_x": spec.front_wall_x - ex,
        "side_walls_y": max(ey - lo, hi - ey),
        "floor_z": ez - spec.floor_z,
        "ceiling_z": spec.ceiling_z - ez,
    }
    far = math.sqrt(
        max(reach["back_wall_x"], reach["front_wall_x"]) ** 2
        + reach["side_walls_y"] ** 2
        + max(reach["floor_z"], reach["ceiling_z"]) ** 2
    )
    if far > MAX_ROOM_REACH_M:
        key = max(reach, key=reach.__getitem__)
        s.fail(
            key,
            f"the room's farthest corner is {far:.2f} m from the camera; ground-truth depth is "
            f"stored up to {MAX_ROOM_REACH_M:g} m (0.1 mm units): bring the walls closer",
        )
    return spec


def parse_light(s: Section) -> LightSpec:
    d = LightSpec()
    spec = LightSpec(
        position=s.vector("position", d.position, 3),  # type: ignore[arg-type]
        ambient=s.number("ambient", d.ambient, ge=0, le=0.95),
    )
    s.finish()
    return spec
