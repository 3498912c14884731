"""Scenario data: the frozen dataclasses one scenario file is parsed into.

:class:`Scenario` holds the camera (and its named presets), the table, the room around it, the
light, the objects, the robot, the trajectory and the simulated monocular-depth error parameters,
with the scene events (a camera bump, :class:`CameraBump`; objects that slide, :class:`ObjectSlide`);
:func:`pose_matrix` turns an object's position and roll-pitch-yaw into a transform. Reading them
from TOML is ``scenario_parse.py``; the public face (loading files, the default scenario,
overrides) is ``scenario.py``, which re-exports all of this.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from ..core.camera import PinholeCamera
from .mde_sim import MdeErrorParams

ObjectKind = Literal["box", "cylinder", "cup", "sphere"]
Material = Literal["diffuse", "reflective", "transparent"]
TrajectoryKind = Literal["random", "pick_place"]
FloorTexture = Literal["tiles", "wood", "plain"]
WallTexture = Literal["paint", "plain"]
OBJECT_KINDS = ("box", "cylinder", "cup", "sphere")
MATERIALS = ("diffuse", "reflective", "transparent")
TRAJECTORY_KINDS = ("random", "pick_place")
FLOOR_TEXTURES = ("tiles", "wood", "plain")
WALL_TEXTURES = ("paint", "plain")
SlideProfile = Literal["min_jerk", "linear"]
SLIDE_PROFILES = ("min_jerk", "linear")
ROOM_PARTS = ("floor", "ceiling", "wall_back", "wall_front", "wall_left", "wall_right", "table_legs")
"""Segmentation labels of the room's parts (reserved: no object may take these names)."""
SIZE_LEN = {"box": 3, "cylinder": 2, "cup": 3, "sphere": 1}
SIZE_DOC = {
    "box": "[x, y, z] edge lengths",
    "cylinder": "[radius, height]",
    "cup": "[radius, height, wall]",
    "sphere": "[radius]",
}


class ScenarioError(ValueError):
    """A scenario file is malformed; the message is one line naming file and key."""


Vec3 = tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class CameraPreset:
    """A named image size and pinhole intrinsics (``[camera] preset``); sources in docs/simulator.md."""

    width: int
    """Image width in pixels."""
    height: int
    """Image height in pixels."""
    fx: float
    """Focal length along u, pixels (fy = fx: square pixels)."""
    doc: str
    """One line: which camera and mode it stands for."""

    @property
    def cx(self) -> float:
        """Principal point u: the image centre (pixel centres at integers)."""
        return (self.width - 1) / 2

    @property
    def cy(self) -> float:
        """Principal point v: the image centre."""
        return (self.height - 1) / 2


# Azure Kinect colour camera at 1280x720: fx = fy ~ 605 px (factory calibrations; the 1920x1080
# mode's ~919 px scaled by 2/3 gives ~613). The default is that camera at a third of the size
# (426.7x240, fx 201.7), cropped to 4:3 around the centre: 77 x 62 degrees, about where the colour
# image and the NFOV depth camera (75 x 65 degrees) overlap, i.e. where a colour pixel has GT depth.
CAMERA_PRESETS: dict[str, CameraPreset] = {
    "kinect_320x240": CameraPreset(
        320, 240, 605.0 / 3, "Azure Kinect colour 720p at 1/3 scale, 4:3 centre crop (77 x 62 deg): the default, fast"
    ),
    "kinect_640x480": CameraPreset(
        640,
        480,
        605.0 * 2 / 3,
        "Azure Kinect colour 720p at 2/3 scale, 4:3 centre crop (77 x 62 deg): the pick-place task",
    ),
    "kinect_720p": CameraPreset(1280, 720, 605.0, "Azure Kinect colour camera, 1280x720 mode (93 x 62 deg)"),
    "kinect_nfov": CameraPreset(
        640, 576, 504.0, "Azure Kinect depth camera, NFOV unbinned 640x576 (65 x 60 deg as a distortion-free pinhole)"
    ),
}
DEFAULT_CAMERA_PRESET = "kinect_320x240"
_DP = CAMERA_PRESETS[DEFAULT_CAMERA_PRESET]


@dataclasses.dataclass(frozen=True)
class CameraBump:
    """A knock to the physical camera that nobody told the software about (``[camera.bump]``).

    From frame ``frame`` on, the images (RGB, ground-truth depth, segmentation, hence the simulated
    relative depth) are taken from the moved pose; the calibration (``CameraSpec.to_camera``, the
    camera of the recording and of every frame) stays the old one. docs/simulator.md, "Scene events".
    """

    frame: int
    """First frame seen from the moved pose, in [0, frames)."""
    translation_m: Vec3 = (0.0, 0.0, 0.0)
    """Where the optical centre moves, in the old camera frame (x right, y down, z forward), metres."""
    rotation_deg: Vec3 = (0.0, 0.0, 0.0)
    """Rotation vector (axis times angle) of the move in the old camera frame, degrees: for small
    angles [tilt about x, pan about y, roll about z]."""
    recalibrated: bool = False
    """The software is told the new pose from ``frame`` on (a re-calibration, or a camera tracked by a
    marker): the frames carry the moved camera. What is left is the depth model's changed view, which
    is what the static-scene anchoring must recover from. A recording has one fixed camera, so
    ``generate`` refuses it; the benchmark runs it in memory."""

    def T_cam_moved(self) -> np.ndarray:
        """(4, 4) pose of the moved camera in the old camera's frame."""
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(np.radians(np.asarray(self.rotation_deg, dtype=np.float64)))[0]
        T[:3, 3] = self.translation_m
        return T

    def apply(self, camera: PinholeCamera) -> PinholeCamera:
        """The moved camera: the intrinsics of ``camera``, its pose moved by this bump."""
        return dataclasses.replace(camera, T_cam_base=np.linalg.inv(self.T_cam_moved()) @ camera.T_cam_base)


@dataclasses.dataclass(frozen=True)
class CameraSpec:
    """The fixed pinhole camera (OpenCV conventions), placed with a look-at pose.

    The defaults are the ``kinect_320x240`` preset, placed as in the paper's setup: an Azure
    Kinect facing the Franka across the table, 1.49 m from the robot base, 0.7 m above the table.
    """

    width: int = _DP.width
    """Image width in pixels."""
    height: int = _DP.height
    """Image height in pixels."""
    fx: float = _DP.fx
    """Focal length in pixels along u."""
    fy: float = _DP.fx
    """Focal length in pixels along v."""
    cx: float = _DP.cx
    """Principal point u in pixels (pixel centres at integers)."""
    cy: float = _DP.cy
    """Principal point v in pixels."""
    eye: Vec3 = (1.3, 0.2, 0.7)
    """Optical centre in the robot base frame, metres."""
    target: Vec3 = (0.3, 0.0, 0.3)
    """Point the optical axis passes through, base frame, metres."""
    up: Vec3 = (0.0, 0.0, 1.0)
    """Base-frame direction that appears "up" in the image."""
    bump: CameraBump | None = None
    """The physical camera moved during the recording, the calibration not (None: it stands still)."""

    @staticmethod
    def from_preset(name: str, **pose: Vec3) -> CameraSpec:
        """The spec of preset ``name`` (a key of :data:`CAMERA_PRESETS`) with an optional pose."""
        p = CAMERA_PRESETS[name]
        return CameraSpec(width=p.width, height=p.height, fx=p.fx, fy=p.fx, cx=p.cx, cy=p.cy, **pose)

    def to_camera(self) -> PinholeCamera:
        """The :class:`PinholeCamera` of this spec: the calibration, whatever ``bump`` says."""
        return PinholeCamera.look_at(
            self.eye,
            self.target,
            width=self.width,
            height=self.height,
            fx=self.fx,
            fy=self.fy,
            cx=self.cx,
            cy=self.cy,
            up_base=self.up,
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
    texture: Literal["checker", "wood"] = "wood"
    """Procedural texture computed from the hit point (``textures.py``): "wood" (planks of flat-sawn
    boards: growth rings, fibres, per-plank tint) or "checker"; both give optical flow features."""
    texture_scale_m: float = 0.14
    """Wood: plank width (rings and fibres scale with it); checker: square edge; metres."""
    color: Vec3 = (0.70, 0.52, 0.34)
    """Base colour (wood: early wood), sRGB in [0, 1]."""
    color2: Vec3 = (0.50, 0.34, 0.20)
    """Second colour of the texture (wood: late wood, the darker rings)."""


@dataclasses.dataclass(frozen=True)
class RoomSpec:
    """The room around the table: floor, four walls and a ceiling, an axis-aligned box of the base frame.

    It exists so that every camera pixel sees a surface (no void behind the table), as a real
    camera does. Table legs stand on the floor under the table's corners.
    """

    enabled: bool = True
    """False: no room (the table floats in a grey void, as before the room existed)."""
    floor_z: float = -0.75
    """Height of the floor (a 0.75 m table); below the table's underside."""
    ceiling_z: float = 1.95
    """Height of the ceiling (2.7 m room height)."""
    back_wall_x: float = -1.0
    """x of the wall behind the robot (the camera faces it), metres."""
    front_wall_x: float = 2.6
    """x of the wall behind the camera, metres."""
    side_walls_y: tuple[float, float] = (-1.8, 1.8)
    """y of the right and left walls (as seen by the default camera), metres."""
    floor_texture: FloorTexture = "tiles"
    """"tiles" (square tiles with grout lines), "wood" (planks) or "plain"."""
    floor_texture_scale_m: float = 0.30
    """Tile edge or plank width, metres."""
    floor_color: Vec3 = (0.70, 0.68, 0.64)
    """Tile (or early-wood) colour, sRGB in [0, 1]."""
    floor_color2: Vec3 = (0.46, 0.45, 0.43)
    """Grout (or late-wood) colour, sRGB in [0, 1]."""
    wall_texture: WallTexture = "paint"
    """"paint" (low-contrast roller texture and a skirting board) or "plain"."""
    wall_color: Vec3 = (0.84, 0.82, 0.76)
    """Wall paint colour, sRGB in [0, 1] (the ceiling is a lighter shade of it)."""
    table_legs: bool = True
    """Four legs from the floor to the table's corners."""


@dataclasses.dataclass(frozen=True)
class LightSpec:
    """The key light (a lamp, inverse-square falloff) plus an ambient term; no shadows."""

    position: Vec3 = (0.9, 0.5, 1.9)
    """Lamp position in the base frame, metres: under the ceiling, above the table, camera side."""
    ambient: float = 0.3
    """Ambient (and camera-side fill) fraction of the shading, in [0, 1)."""


@dataclasses.dataclass(frozen=True)
class ObjectSlide:
    """An object sliding from its pose to ``to`` (``slide_*`` keys of ``[[objects]]``, ``trajectories.slide_poses``)."""

    to: Vec3
    """Position of the centre at the end, base frame, metres."""
    frames: tuple[int, int]
    """(start, end), start < end: at ``position`` up to frame start, at ``to`` from frame end on."""
    yaw: float | None = None
    """Yaw (radians) at the end, interpolated like the position; None: the object keeps its yaw."""
    profile: SlideProfile = "min_jerk"
    """"min_jerk" (starts and stops smoothly: a pushed object) or "linear" (constant speed: a walk)."""


@dataclasses.dataclass(frozen=True)
class ObjectSpec:
    """One rigid object (on the table, or clutter in the room), built from a trimesh primitive."""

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
    slide: ObjectSlide | None = None
    """How it moves during the recording (None: it stands still, unless the trajectory picks it)."""

    def T_base_object(self) -> np.ndarray:
        """(4, 4) pose of the object frame in the base frame (where a sliding object starts)."""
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
    mesh_kind: Literal["collision", "visual"] = "visual"
    """Rendered meshes: "visual" (135k triangles with the Panda's own colours, one static BVH per link;
    ``benchmarks/generate.py`` measures the speed) or "collision" (2.4k triangles, coarser and larger
    than the arm). Observations ray-cast the same meshes: the robot's geometry is known."""
    keypoints: str = ""
    """Keypoint spec TOML path ("" = urdf/panda_keypoints.toml); relative to the scenario file."""


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Everything that determines one simulated recording."""

    camera: CameraSpec = CameraSpec()
    table: TableSpec = TableSpec()
    room: RoomSpec = RoomSpec()
    light: LightSpec = LightSpec()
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

    @property
    def label(self) -> str:
        """How messages name the scenario: its file, or "scenario" for one built in code."""
        return "scenario" if self.source_path is None else str(self.source_path)

    def input_files(self) -> dict[str, Path]:
        """What a simulation of it reads, by key: "scenario" (its file), "robot.urdf", "robot.keypoints"."""
        files = {"scenario": self.source_path, "robot.urdf": self.robot.urdf, "robot.keypoints": self.robot.keypoints}
        return {k: self.resolve(str(v)) for k, v in files.items() if v}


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
