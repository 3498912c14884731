"""The marker pick-and-place task of the paper (section "Marker pick place task", Table II): trial
placements, the pixel detector, and the physical success criteria.

Placements. Each trial puts the default scenario's ``marker`` (a lying cylinder, radius 1 cm,
length 13 cm) and ``cup`` (radius 4.5 cm, height 10 cm) at seeded random spots of the workspace
(base distance 0.35..0.70 m, 8 cm clear of every other object's footprint and of each other by
0.18 m). Two numbers classify a marker placement (``camera distance`` = horizontal distance from
the camera's optical centre; ``misalignment`` = angle between the marker axis and the horizontal
direction perpendicular to the line of sight, folded into [0, 90] degrees, 0 = lying across the
image at constant depth):

| config | camera distance | misalignment |
| --- | --- | --- |
| easy | >= 1.20 m (far side of the table) | <= 20 deg |
| intermediate | 1.05 .. 1.20 m | 20 .. 45 deg |
| hard | < 1.05 m ("near the camera", any angle <= 70 deg) or any distance with 45 .. 70 deg ("diagonal") |

The configuration of trial k is ``CONFIGS[k % 3]`` so every run of N >= 3 trials has all three.

Detector. Goal and marker are *pixels*, as a detector would give them: the centroid of the
object's segmentation pixels (and, for the marker, the principal axis of those pixels). 3D object
positions are never read by the controller; only the object models (radius, length, cup height)
and the table height (the robot stands on it) are known.

Success criteria (geometry of the Panda hand, collision meshes, TCP = ``panda_hand_tcp``):

* grasp, evaluated when the fingers close, with e = the true marker centre in the TCP frame (x
  along the marker axis as commanded, y = closing direction, z = down the fingers):
  |e_y| < FINGER_HALF_GAP - r (0.04 - 0.01 = 30 mm); |e_x| < L/2 - PAD_HALF_WIDTH (54 mm);
  marker centre between the fingertips and the top of the pads, PAD_ABOVE_TIP (26 mm) above the
  tips; the yaw between the marker axis and the hand's x axis below asin((2 FINGER_HALF_GAP - 2r)
  / L) (27 deg: a skewed rod no longer fits between the open fingers); the fingertips not more than
  TABLE_PENETRATION_TOL (5 mm) below the table top (a real arm stops on contact).
* place, evaluated when the fingers open: the marker centre's horizontal distance to the cup axis
  below the cup's inner (opening) radius and its lowest point above the rim.

Success = grasp and place.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from ..core.camera import PinholeCamera
from ..observe.support_plane import plane_depth
from ..sim.scenario_spec import ObjectSpec, Scenario

Config = Literal["easy", "intermediate", "hard"]
CONFIGS: tuple[Config, ...] = ("easy", "intermediate", "hard")

FINGER_HALF_GAP_M = 0.04
"""Half the gap between the open Panda fingers' inner faces (finger joint at its 0.04 m limit)."""
TIP_BELOW_TCP_M = 0.0095
"""The fingertips lie this far below (along the hand z) the TCP (collision meshes: 0.1129 - 0.1034)."""
PAD_ABOVE_TIP_M = 0.026
"""Length of the finger pads from the tip up (contact faces of the collision meshes)."""
PAD_HALF_WIDTH_M = 0.011
"""Half the finger width along the hand x axis."""
TABLE_PENETRATION_TOL_M = 0.005
"""Fingertips deeper than this below the table top count as a collision (the arm would stop)."""

_WORKSPACE_BASE_R = (0.35, 0.70)
_CLEARANCE_M = 0.08
_CUP_MARKER_MIN_M = 0.18


@dataclasses.dataclass(frozen=True)
class Placement:
    """Where one trial puts the marker and the cup (table top = scenario ``table.top_z``)."""

    config: Config
    """easy / intermediate / hard (module docstring)."""
    marker_xy: tuple[float, float]
    """Marker centre, base frame, metres."""
    marker_axis_yaw: float
    """Azimuth of the marker's axis in the base frame, radians."""
    cup_xy: tuple[float, float]
    """Cup axis, base frame, metres."""
    camera_distance_m: float
    """Horizontal distance from the camera centre to the marker."""
    misalignment_deg: float
    """Marker axis vs. the horizontal perpendicular to the line of sight, degrees in [0, 90]."""


def _misalignment_deg(camera_xy: np.ndarray, xy: np.ndarray, axis_yaw: float) -> float:
    v = xy - camera_xy
    across = math.atan2(v[1], v[0]) + math.pi / 2
    d = abs((axis_yaw - across + math.pi / 2) % math.pi - math.pi / 2)
    return math.degrees(d)


def classify(camera_xy: np.ndarray, xy: np.ndarray, axis_yaw: float) -> Config | None:
    """The configuration a marker placement belongs to (None: in no band, e.g. far and skewed)."""
    dist = float(np.hypot(*(np.asarray(xy) - camera_xy)))
    mis = _misalignment_deg(camera_xy, np.asarray(xy, float), axis_yaw)
    if mis > 70.0:
        return None
    if dist < 1.05 or mis >= 45.0:
        return "hard"
    if dist >= 1.20 and mis <= 20.0:
        return "easy"
    if 1.05 <= dist < 1.20 and 20.0 < mis < 45.0:
        return "intermediate"
    return None


def _footprint_radius(obj: ObjectSpec) -> float:
    if obj.kind == "box":
        return 0.5 * math.hypot(obj.size[0], obj.size[1])
    if obj.kind == "cylinder" and abs(math.cos(obj.rpy[0]) * math.cos(obj.rpy[1])) < 0.7:
        return 0.5 * obj.size[1]  # lying cylinder: half its length
    return obj.size[0]


def sample_placement(
    scenario: Scenario,
    config: Config,
    rng: np.random.Generator,
    *,
    pick: str = "marker",
    place: str = "cup",
    max_tries: int = 20000,
) -> Placement:
    """Rejection-sample a placement of ``config`` (positions uniform over the workspace ring)."""
    cam_xy = np.asarray(scenario.camera.eye[:2], dtype=np.float64)
    others = [o for o in scenario.objects if o.name not in (pick, place)]
    cup_r = scenario.object(place).size[0]

    def clear(xy: np.ndarray, radius: float) -> bool:
        r = float(np.hypot(*xy))
        if not (_WORKSPACE_BASE_R[0] <= r <= _WORKSPACE_BASE_R[1]) or xy[0] < 0.2:
            return False
        return all(
            np.hypot(xy[0] - o.position[0], xy[1] - o.position[1]) > radius + _footprint_radius(o) + _CLEARANCE_M
            for o in others
        )

    for _ in range(max_tries):
        xy = np.array([rng.uniform(0.2, 0.72), rng.uniform(-0.45, 0.45)])
        yaw = float(rng.uniform(-math.pi / 2, math.pi / 2))
        if not clear(xy, 0.02) or classify(cam_xy, xy, yaw) != config:
            continue
        for _ in range(200):
            cxy = np.array([rng.uniform(0.2, 0.72), rng.uniform(-0.45, 0.45)])
            if clear(cxy, cup_r) and np.hypot(*(cxy - xy)) > _CUP_MARKER_MIN_M:
                return Placement(
                    config=config,
                    marker_xy=(float(xy[0]), float(xy[1])),
                    marker_axis_yaw=yaw,
                    cup_xy=(float(cxy[0]), float(cxy[1])),
                    camera_distance_m=float(np.hypot(*(xy - cam_xy))),
                    misalignment_deg=_misalignment_deg(cam_xy, xy, yaw),
                )
    raise ValueError(f"no {config} placement found in {max_tries} tries: check the camera and the table")


def with_camera_preset(scenario: Scenario, preset: str) -> Scenario:
    """The scenario seen through another ``CAMERA_PRESETS`` camera, at the same pose (the task's camera)."""
    from ..sim.scenario_spec import CAMERA_PRESETS

    if preset not in CAMERA_PRESETS:
        raise ValueError(f"unknown camera preset {preset!r}; choose from {', '.join(CAMERA_PRESETS)}")
    p = CAMERA_PRESETS[preset]
    cam = dataclasses.replace(scenario.camera, width=p.width, height=p.height, fx=p.fx, fy=p.fx, cx=p.cx, cy=p.cy)
    return dataclasses.replace(scenario, camera=cam)


def placed_scenario(scenario: Scenario, placement: Placement, *, pick: str = "marker", place: str = "cup") -> Scenario:
    """The scenario with the marker lying on the table and the cup standing at the placement."""
    top = scenario.table.top_z
    objs = []
    for o in scenario.objects:
        if o.name == pick:
            # R = Rz(yaw) Rx(pi/2) maps the cylinder axis (local z) to (sin yaw, -cos yaw, 0)
            yaw = placement.marker_axis_yaw + math.pi / 2
            o = dataclasses.replace(o, position=(*placement.marker_xy, top + o.size[0]), rpy=(math.pi / 2, 0.0, yaw))
        elif o.name == place:
            o = dataclasses.replace(o, position=(*placement.cup_xy, top + 0.5 * o.size[1]), rpy=(0.0, 0.0, 0.0))
        objs.append(o)
    return dataclasses.replace(scenario, objects=tuple(objs))


# ---------------------------------------------------------------------------------- detector
@dataclasses.dataclass(frozen=True)
class Detection:
    """An object found in one segmentation image."""

    uv_px: np.ndarray
    """(2,) centroid pixel (u, v) of the object's pixels."""
    num_px: int
    """Number of pixels of the object."""
    axis_end_px: np.ndarray
    """(2, 2) two pixels on the principal axis, centroid -/+ sqrt(3) std (a uniform rod's ends)."""


def detect(seg: np.ndarray, seg_id: int) -> Detection | None:
    """Centroid and principal axis of the pixels labelled ``seg_id`` (None if fewer than 3)."""
    v, u = np.nonzero(seg == seg_id)
    if len(u) < 3:
        return None
    pts = np.stack([u, v], axis=1).astype(np.float64)
    c = pts.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((pts - c).T))
    half = math.sqrt(3.0 * max(w[-1], 0.0)) * 0.8  # stay inside the rod's ends (their depth is the rod's)
    ends = np.stack([c - half * V[:, -1], c + half * V[:, -1]])
    return Detection(uv_px=c, num_px=len(u), axis_end_px=ends)


def axis_point_behind_surface(
    camera: PinholeCamera, uv_px: np.ndarray, p_surface: np.ndarray, axis_dir: np.ndarray, radius: float
) -> np.ndarray:
    """The point of a cylinder's axis on the ray through ``uv_px``, from the surface point it shows.

    A centroid ray of a cylinder passes (nearly) through its axis; the visible surface is then
    ``radius`` from the axis, measured perpendicular to the axis, so the axis lies
    ``radius / |d - (d.a) a|`` further along the unit ray d. This is the goal offset of both goals.
    """
    d = camera.backproject(np.asarray(uv_px, float)[None], np.ones(1))[0] - camera.position_base
    d /= np.linalg.norm(d)
    a = np.asarray(axis_dir, float) / np.linalg.norm(axis_dir)
    perp = float(np.linalg.norm(d - (d @ a) * a))
    return np.asarray(p_surface, float) + d * radius / max(perp, 0.2)


# -------------------------------------------------------------------------- success criteria
@dataclasses.dataclass(frozen=True)
class GraspResult:
    """Outcome of closing the fingers."""

    success: bool
    reason: str
    """"ok" or the first failed condition."""
    error_tcp_mm: tuple[float, float, float]
    """True marker centre in the TCP frame (x along the hand's x, y closing, z down), mm."""
    yaw_error_deg: float
    """Angle between the marker axis and the hand x axis, degrees in [0, 90]."""


def grasp_check(
    T_base_tcp: np.ndarray,
    marker_center: np.ndarray,
    marker_axis: np.ndarray,
    *,
    radius: float,
    length: float,
    table_top_z: float = 0.0,
    commanded_penetration_m: float | None = None,
    max_penetration_m: float = 0.02,
) -> GraspResult:
    """The grasp criterion of the module docstring (true poses, not estimates).

    ``commanded_penetration_m``: with compliant contact (the hand stopped on the table), the deepest commanded
    fingertip depth below the table top; the grasp fails as ``table_collision`` beyond ``max_penetration_m``.
    None: rigid hand, tips more than ``TABLE_PENETRATION_TOL_M`` below the top fail.
    """
    R, p = T_base_tcp[:3, :3], T_base_tcp[:3, 3]
    e = R.T @ (np.asarray(marker_center, float) - p)
    a = np.asarray(marker_axis, float) / np.linalg.norm(marker_axis)
    yaw_err = math.degrees(math.acos(min(1.0, abs(float(a @ R[:, 0])))))
    tip_z = (p + R[:, 2] * TIP_BELOW_TCP_M)[2]
    max_yaw = math.degrees(math.asin(min(1.0, (2 * FINGER_HALF_GAP_M - 2 * radius) / length)))
    if commanded_penetration_m is not None:
        collided = commanded_penetration_m > max_penetration_m or tip_z < table_top_z - TABLE_PENETRATION_TOL_M
    else:
        collided = tip_z < table_top_z - TABLE_PENETRATION_TOL_M
    if collided:
        reason = "table_collision"
    elif abs(e[1]) >= FINGER_HALF_GAP_M - radius:
        reason = "lateral"
    elif abs(e[0]) >= 0.5 * length - PAD_HALF_WIDTH_M:
        reason = "along_axis"
    elif not (TIP_BELOW_TCP_M - PAD_ABOVE_TIP_M <= e[2] <= TIP_BELOW_TCP_M):
        reason = "vertical"
    elif yaw_err >= max_yaw:
        reason = "yaw"
    else:
        reason = "ok"
    return GraspResult(
        success=reason == "ok", reason=reason, error_tcp_mm=tuple(float(x) * 1000 for x in e), yaw_error_deg=yaw_err
    )  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class PlaceResult:
    """Outcome of opening the fingers above the cup."""

    success: bool
    reason: str
    horizontal_error_mm: float
    """Horizontal distance of the marker centre from the cup axis, mm."""
    height_above_rim_mm: float
    """Marker's lowest point (centre - radius) above the rim, mm."""


def place_check(
    marker_center: np.ndarray, cup_axis_xy: np.ndarray, *, cup_inner_radius: float, rim_z: float, marker_radius: float
) -> PlaceResult:
    """The place criterion of the module docstring (true poses)."""
    c = np.asarray(marker_center, float)
    h_err = float(np.hypot(*(c[:2] - np.asarray(cup_axis_xy, float))))
    above = float(c[2] - marker_radius - rim_z)
    reason = (
        "ok"
        if h_err < cup_inner_radius and above > 0
        else ("outside_opening" if h_err >= cup_inner_radius else "below_rim")
    )
    return PlaceResult(
        success=reason == "ok", reason=reason, horizontal_error_mm=h_err * 1000, height_above_rim_mm=above * 1000
    )


def point_at_height(origin: np.ndarray, through: np.ndarray, z: float) -> np.ndarray:
    """The point at height ``z`` on the line from ``origin`` (e.g. the camera centre) through ``through``."""
    return origin + (through - origin) * (z - origin[2]) / (through[2] - origin[2])


def cup_axis_on_table(
    camera: PinholeCamera, seg: np.ndarray, seg_id: int, *, table_z: float, radius: float, iters: int = 20
) -> np.ndarray | None:
    """The cup axis (x, y) from its silhouette's bottom contour and the known table plane (no depth).

    A cup standing on the table shows the front half of its base circle as the lowest cup pixel of
    each image column (the pixel centre lies <= 0.5 px inside the edge). Each such pixel's ray meets
    the plane z = ``table_z`` on (nearly) that circle; a circle of the known outer ``radius`` is
    fitted to those points (Gauss-Newton on |p_i - c| - radius, started one radius behind their
    mean, away from the camera). Only the detector's pixels, the calibrated camera and the table
    the robot stands on are used. None if fewer than 5 columns or the rays miss the plane.
    """
    v, u = np.nonzero(seg == seg_id)
    if len(u) < 5:
        return None
    cols = np.unique(u)
    v_low = np.array([v[u == c].max() for c in cols], dtype=np.float64) + 0.5  # pixel bottom edge
    if len(cols) < 5:
        return None
    depth, p = plane_depth(camera, np.stack([cols.astype(np.float64), v_low], axis=1), table_z)
    ok = np.isfinite(depth)  # rays that meet the plane in front of the camera
    if ok.sum() < 5:
        return None
    p = p[ok, :2]
    away = p.mean(axis=0) - camera.position_base[:2]
    c = p.mean(axis=0) + radius * away / max(float(np.linalg.norm(away)), 1e-9)
    for _ in range(iters):
        diff = c - p
        n = np.linalg.norm(diff, axis=1)
        J = diff / np.maximum(n, 1e-12)[:, None]
        step = np.linalg.lstsq(J, -(n - radius), rcond=None)[0]
        c = c + step
        if np.linalg.norm(step) < 1e-7:
            break
    return c if np.all(np.isfinite(c)) else None


def marker_yaw_on_table(camera: PinholeCamera, seg: np.ndarray, seg_id: int, *, plane_z: float) -> float | None:
    """The yaw (rad, mod π) of a rod lying on the table from its pixels and the known table (no depth).

    Every marker pixel's ray is cast onto the horizontal plane z = ``plane_z`` (the axis height, table
    top + radius); the principal axis of those points is the rod's direction. Planes of other heights
    give points scaled about the camera's foot point, i.e. the same axis. None if fewer than 3 pixels or
    the rays miss the plane.
    """
    v, u = np.nonzero(seg == seg_id)
    if len(u) < 3:
        return None
    depth, p = plane_depth(camera, np.stack([u, v], axis=1).astype(np.float64), plane_z)
    if not np.all(np.isfinite(depth)):
        return None
    p = p[:, :2]
    _, V = np.linalg.eigh(np.cov((p - p.mean(axis=0)).T))
    return math.atan2(V[1, -1], V[0, -1])
