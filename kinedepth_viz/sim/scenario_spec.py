"""Scenario data: the frozen dataclasses one scenario file is parsed into.

:class:`Scenario` holds the camera, the table, the objects, the robot, the trajectory and the
simulated monocular-depth error parameters; :func:`pose_matrix` turns an object's position and
roll-pitch-yaw into a transform. Reading them from TOML is ``scenario_parse.py``; the public face
(loading files, the default scenario, overrides) is ``scenario.py``, which re-exports all of this.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Literal

import numpy as np

from ..core.camera import PinholeCamera
from .mde_sim import MdeErrorParams

ObjectKind = Literal["box", "cylinder", "cup", "sphere"]
Material = Literal["diffuse", "reflective", "transparent"]
TrajectoryKind = Literal["random", "pick_place"]
OBJECT_KINDS = ("box", "cylinder", "cup", "sphere")
MATERIALS = ("diffuse", "reflective", "transparent")
TRAJECTORY_KINDS = ("random", "pick_place")
_SIZE_LEN = {"box": 3, "cylinder": 2, "cup": 3, "sphere": 1}
_SIZE_DOC = {
    "box": "[x, y, z] edge lengths",
    "cylinder": "[radius, height]",
    "cup": "[radius, height, wall]",
    "sphere": "[radius]",
}


class ScenarioError(ValueError):
    """A scenario file is malformed; the message is one line naming file and key."""


Vec3 = tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """The fixed pinhole camera (OpenCV conventions), placed with a look-at pose."""

    width: int = 320
    """Image width in pixels."""
    height: int = 240
    """Image height in pixels."""
    fx: float = 260.0
    """Focal length in pixels along u."""
    fy: float = 260.0
    """Focal length in pixels along v."""
    cx: float = 159.5
    """Principal point u in pixels (pixel centres at integers)."""
    cy: float = 119.5
    """Principal point v in pixels."""
    eye: Vec3 = (1.5, 0.6, 1.0)
    """Optical centre in the robot base frame, metres."""
    target: Vec3 = (0.35, 0.0, 0.3)
    """Point the optical axis passes through, base frame, metres."""
    up: Vec3 = (0.0, 0.0, 1.0)
    """Base-frame direction that appears "up" in the image."""

    def to_camera(self) -> PinholeCamera:
        """The :class:`PinholeCamera` of this spec."""
        return PinholeCamera.look_at(
            self.eye, self.target, width=self.width, height=self.height,
            fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy, up_base=self.up,
        )


@dataclasses.dataclass(frozen=True)
class TableSpec:
    """The table the robot stands on. Its top face is the plane z = ``top_z`` of the base frame."""

    size: Vec3 = (1.3, 1.2, 0.05)
    """[x, y, thickness] in metres."""
    center_xy: tuple[float, float] = (0.35, 0.0)
    """Centre of the top face in the base frame, metres."""
    top_z: float = 0.0
    """Height of the top face (the Panda's base stands at z = 0)."""
    texture: Literal["checker", "wood"] = "checker"
    """Procedural texture computed from the hit point, so optical flow has features to track."""
    texture_scale_m: float = 0.05
    """Checker square edge, or wood grain period, in metres."""
    color: Vec3 = (0.62, 0.47, 0.32)
    """Base colour, sRGB in [0, 1]."""
    color2: Vec3 = (0.42, 0.30, 0.20)
    """Second colour of the texture."""


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One rigid object on the table, built from a trimesh primitive."""

    name: str
    """Unique name; also its segmentation label."""
    kind: ObjectKind
    """Primitive: "box", "cylinder", "cup" (open cylinder with a bottom), or "sphere"."""
    size: tuple[float, ...]
    """box [x, y, z]; cylinder [radius, height]; cup [radius, height, wall]; sphere [radius]; metres."""
    position: Vec3
    """Centre of the primitive in the base frame (cylinders and cups are centred along their axis)."""
    rpy: Vec3 = (0.0, 0.0, 0.0)
    """Roll, pitch, yaw in radians (extrinsic x-y-z), base frame."""
    color: Vec3 = (0.5, 0.5, 0.5)
    """sRGB colour in [0, 1]."""
    material: Material = "diffuse"
    """"diffuse", "reflective" (mirror-like highlights) or "transparent" (see-through)."""

    def T_base_object(self) -> np.ndarray:
        """(4, 4) pose of the object frame in the base frame."""
        return pose_matrix(self.position, self.rpy)


@dataclasses.dataclass(frozen=True)
class TrajectorySpec:
    """How the joint trajectory is made (see ``trajectories.py``)."""

    kind: TrajectoryKind = "random"
    """"random": random in-view waypoints joined by minimum-jerk segments; "pick_place"."""
    segment_s: tuple[float, float] = (1.5, 3.0)
    """Range of a segment's duration between two waypoints, seconds (drawn uniformly)."""
    margin_px: float = 20.0
    """The hand must project at least this far inside the image at every frame."""
    min_link_height_m: float = 0.08
    """Every link frame from panda_link3 on, and the hand, stays this far above the table top."""
    max_joint_speed: float = 1.0
    """Segments are stretched so that no joint exceeds this speed (rad/s), on average."""
    pick_object: str = "marker"
    """pick_place: name of the object to grasp."""
    place_object: str = "cup"
    """pick_place: name of the object to move over."""
    approach_height_m: float = 0.12
    """pick_place: height of the pre-grasp pose of the hand TCP above the object's centre."""


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """Which robot, which meshes, which keypoints."""

    urdf: str = ""
    """URDF path ("" = the Panda from example-robot-data); relative to the scenario file."""
    mesh_kind: Literal["collision", "visual"] = "collision"
    """Rendered meshes: "collision" (2.4k triangles, ~20 ms per 320x240 frame) or "visual"
    (135k triangles with the Panda's own colours, ~15x slower: embree rebuilds its BVH each pose)."""
    keypoints: str = ""
    """Keypoint spec TOML path ("" = urdf/panda_keypoints.toml); relative to the scenario file."""


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Everything that determines one simulated recording."""

    camera: CameraSpec = CameraSpec()
    table: TableSpec = TableSpec()
    objects: tuple[ObjectSpec, ...] = ()
    robot: RobotSpec = RobotSpec()
    trajectory: TrajectorySpec = TrajectorySpec()
    mde: MdeErrorParams = dataclasses.field(default_factory=MdeErrorParams)
    frames: int = 180
    """Number of frames."""
    fps: float = 15.0
    """Frame rate, frames per second."""
    seed: int = 0
    """Seed of every random draw (trajectory, MDE errors)."""
    source_path: Path | None = dataclasses.field(default=None, compare=False)
    """File the scenario was read from (relative paths inside are resolved against its folder)."""
    text: str = dataclasses.field(default="", compare=False, repr=False)
    """The TOML text it was parsed from, verbatim (stored in the recording)."""

    def object(self, name: str) -> ObjectSpec:
        """The object called ``name``."""
        for obj in self.objects:
            if obj.name == name:
                return obj
        raise KeyError(f"no object named {name!r} (have {[o.name for o in self.objects]})")

    def resolve(self, path: str) -> Path:
        """A path from the scenario, relative to the scenario file's folder."""
        p = Path(path).expanduser()
        if not p.is_absolute() and self.source_path is not None:
            p = self.source_path.parent / p
        return p


def pose_matrix(position: Vec3, rpy: Vec3) -> np.ndarray:
    """(4, 4) transform from a position and roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = position
    return T
