"""The room around the table: floor, walls, ceiling and table legs, and the textures of big surfaces.

:func:`room_parts` turns a scenario's :class:`~kinedepth_viz.sim.scenario.RoomSpec` into static
meshes in the base frame: the floor (z = ``floor_z``), the ceiling, the back and front walls (x =
``back_wall_x``, ``front_wall_x``), the right and left walls (y = ``side_walls_y``) and four table
legs. Each wall is one exact plane (two triangles), so a pixel's ground-truth depth on it is the
ray/plane intersection. Segmentation labels are :data:`~kinedepth_viz.sim.scenario.ROOM_PARTS`.

:func:`surface_albedo` gives the linear albedo of the table top and the room's parts at hit points
(procedural, ``textures.py``); every other part is shaded with its flat face colour.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from .scenario_spec import RoomSpec, Scenario, TableSpec
from .textures import checker_albedo, paint_albedo, srgb_to_linear, tile_albedo, wood_albedo

LEG_SIZE_M = 0.06
"""Edge of a table leg's square section."""
LEG_INSET_M = 0.06
"""Distance of a leg's outer faces from the table's edges."""
_WALL_SEEDS = {"wall_back": 21, "wall_front": 22, "wall_left": 23, "wall_right": 24}


@dataclasses.dataclass(frozen=True)
class RoomPart:
    """One static part of the room, already in the base frame."""

    name: str
    """Segmentation label, one of ``ROOM_PARTS``."""
    mesh: trimesh.Trimesh
    """Triangles in the base frame, metres."""
    color: tuple[float, float, float]
    """Flat sRGB colour in [0, 1] (face colour; textured parts replace it per pixel)."""


def _quad(corners: list[list[float]]) -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=np.asarray(corners, dtype=np.float64), faces=[[0, 1, 2], [0, 2, 3]], process=False)


def ceiling_color(room: RoomSpec) -> tuple[float, float, float]:
    """The ceiling's sRGB colour: the wall paint, lightened."""
    return tuple(float(c) for c in 0.6 * np.asarray(room.wall_color) + 0.4)  # type: ignore[return-value]


def table_legs(table: TableSpec, floor_z: float) -> trimesh.Trimesh:
    """Four square legs from the floor to the table's underside, inset from its corners."""
    top = table.top_z - table.size[2]
    h = top - floor_z
    legs = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            leg = trimesh.creation.box(extents=(LEG_SIZE_M, LEG_SIZE_M, h))
            off = 0.5 * np.asarray(table.size[:2]) - LEG_INSET_M - 0.5 * LEG_SIZE_M
            leg.apply_translation(
                [table.center_xy[0] + sx * off[0], table.center_xy[1] + sy * off[1], floor_z + 0.5 * h]
            )
            legs.append(leg)
    return trimesh.util.concatenate(legs)


def room_parts(scenario: Scenario) -> list[RoomPart]:
    """The room's static parts (empty if ``room.enabled`` is false)."""
    r = scenario.room
    if not r.enabled:
        return []
    x0, x1 = r.back_wall_x, r.front_wall_x
    y0, y1 = r.side_walls_y
    z0, z1 = r.floor_z, r.ceiling_z
    walls = {
        "floor": [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0]],
        "ceiling": [[x0, y0, z1], [x0, y1, z1], [x1, y1, z1], [x1, y0, z1]],
        "wall_back": [[x0, y0, z0], [x0, y1, z0], [x0, y1, z1], [x0, y0, z1]],
        "wall_front": [[x1, y0, z0], [x1, y0, z1], [x1, y1, z1], [x1, y1, z0]],
        "wall_right": [[x0, y0, z0], [x0, y0, z1], [x1, y0, z1], [x1, y0, z0]],
        "wall_left": [[x0, y1, z0], [x1, y1, z0], [x1, y1, z1], [x0, y1, z1]],
    }
    parts = []
    for name, corners in walls.items():
        color = r.floor_color if name == "floor" else ceiling_color(r) if name == "ceiling" else r.wall_color
        parts.append(RoomPart(name, _quad(corners), color))
    if r.table_legs:
        parts.append(RoomPart("table_legs", table_legs(scenario.table, z0), scenario.table.color2))
    return parts


def table_albedo(p_base: np.ndarray, table: TableSpec) -> np.ndarray:
    """(N, 3) linear albedo of the table at base-frame points (N, 3): planks along x, or a checker."""
    c1, c2 = srgb_to_linear(table.color), srgb_to_linear(table.color2)
    x, y = p_base[:, 0], p_base[:, 1]
    if table.texture == "checker":
        return checker_albedo(x, y, table.texture_scale_m, c1, c2)
    return wood_albedo(x, y, table.texture_scale_m, c1, c2, seed=11)


def surface_albedo(name: str, p_base: np.ndarray, scenario: Scenario) -> np.ndarray | None:
    """(N, 3) linear albedo of the textured part ``name`` at base-frame points (N, 3), or None.

    None: the part has no texture (the robot, objects, table legs); the renderer uses its colour.
    """
    r = scenario.room
    x, y, z = p_base[:, 0], p_base[:, 1], p_base[:, 2]
    if name == "table":
        return table_albedo(p_base, scenario.table)
    if name == "floor":
        c1, c2 = srgb_to_linear(r.floor_color), srgb_to_linear(r.floor_color2)
        if r.floor_texture == "tiles":
            return tile_albedo(x - r.back_wall_x, y - r.side_walls_y[0], r.floor_texture_scale_m, c1, c2, seed=3)
        if r.floor_texture == "wood":
            return wood_albedo(x, y, r.floor_texture_scale_m, c1, c2, seed=5)
        return np.tile(c1, (len(x), 1))
    if name in ("wall_back", "wall_front", "wall_left", "wall_right", "ceiling"):
        along = y if name in ("wall_back", "wall_front") else x
        if name == "ceiling":
            base = srgb_to_linear(ceiling_color(r))
            if r.wall_texture == "plain":
                return np.tile(base, (len(x), 1))
            return paint_albedo(x, y, np.full(len(x), np.inf, np.float32), base, seed=9)
        paint = srgb_to_linear(r.wall_color)
        if r.wall_texture == "plain":
            return np.tile(paint, (len(x), 1))
        return paint_albedo(along, z, (z - r.floor_z).astype(np.float32), paint, seed=_WALL_SEEDS[name])
    return None
