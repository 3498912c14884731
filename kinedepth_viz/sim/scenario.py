"""Scenario files: one TOML file that fully determines a simulated recording.

A scenario holds the camera (intrinsics, size, pose), the table and the objects on it, the
simulated monocular-depth error parameters, the trajectory and the frame count, rate and seed.
``kinedepth-viz generate --dump-scenario`` prints the commented default
(``default_scenario.toml`` next to this module); every key is optional and falls back to the
values in the code, which equal the default file's.

Parsing uses ``tomllib`` and validates every key, raising :class:`ScenarioError` with one line
that names the file and the key, e.g. ``scenario.toml: camera.fx: must be > 0``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..camera import PinholeCamera
from .mde_sim import MdeErrorParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

DEFAULT_SCENARIO_PATH = Path(__file__).with_name("default_scenario.toml")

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


# --------------------------------------------------------------------------- parsing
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

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(unknown[0], "unknown key")


def _parse_camera(s: _Section) -> CameraSpec:
    d = CameraSpec()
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
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    else:
        fx = s.number("fx", d.fx * width / d.width, gt=0)
        fy = s.number("fy", fx, gt=0)
        cx = s.number("cx", (width - 1) / 2)
        cy = s.number("cy", (height - 1) / 2)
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


def _parse_object(s: _Section) -> ObjectSpec:
    name = s.string("name", None)
    if not name or name in ("background", "table"):
        s.fail("name", f"must be a non-empty name other than 'background' and 'table', got {name!r}")
    kind = s.string("kind", None, OBJECT_KINDS)
    size = s.vector("size", None, _SIZE_LEN[kind], gt=0)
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
    defaults = MdeErrorParams()
    values = {}
    for field in dataclasses.fields(MdeErrorParams):
        default = getattr(defaults, field.name)
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            continue  # only plain numbers are configurable from a scenario
        values[field.name] = s.number(field.name, default, integer=isinstance(default, int))
    s.finish()
    try:
        return dataclasses.replace(defaults, **values)
    except (TypeError, ValueError) as exc:  # MdeErrorParams validates its own ranges
        s.fail("", str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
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
        camera=camera, table=table, objects=objects, robot=robot, trajectory=trajectory, mde=mde,
        frames=root.number("frames", Scenario.frames, gt=0, integer=True),
        fps=root.number("fps", Scenario.fps, gt=0),
        seed=root.number("seed", Scenario.seed, ge=0, integer=True),
        source_path=path, text=text,
    )
    root.finish()
    return scenario


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read a scenario file (None: the bundled default). Raises ScenarioError or OSError."""
    p = DEFAULT_SCENARIO_PATH if path is None else Path(path)
    try:
        text = default_scenario_text() if path is None else p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such file") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{p}: not UTF-8 text") from None
    return parse_scenario(text, source=p.name if path is None else str(p), path=p.resolve())


_MDE_MARKER = "# @MDE_DEFAULTS@"
_MDE_COMMENTS = {
    "scale_init": "raw units per 1/m",
    "log_scale_walk_std": "per-frame random walk of log(scale)",
    "shift_walk_std": "per-frame random walk of the shift",
    "jump_prob": "per-frame probability of a scale/shift jump",
    "gamma": "d -> d_ref (d / d_ref)^gamma",
    "near_bias_frac": "near objects over-estimated (fraction of disparity)",
    "bias_field_amp": "smooth 'wobbly surface' field",
    "patch_px": "ViT patch grid: edge smoothing, flying pixels",
    "thin_kernel_frac": "thin structures smeared into the background",
    "transparent_strength": "transparent/reflective pixels take the depth behind them",
    "noise_std": "spatially correlated multiplicative noise",
}


def _mde_lines() -> str:
    """``key = value`` lines of every numeric MdeErrorParams field at its default (never drifts)."""
    lines = []
    for field in dataclasses.fields(MdeErrorParams):
        value = getattr(MdeErrorParams(), field.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        line = f"{field.name} = {value!r}"
        if field.name in _MDE_COMMENTS:
            line = f"{line:<34}# {_MDE_COMMENTS[field.name]}"
        lines.append(line)
    return "\n".join(lines)


def default_scenario_text() -> str:
    """The commented default scenario file, as ``--dump-scenario`` prints it.

    Its ``[mde]`` section is filled from :class:`MdeErrorParams`' defaults, so it never drifts
    from the error model's code.
    """
    lines = DEFAULT_SCENARIO_PATH.read_text(encoding="utf-8").splitlines()
    out = [_mde_lines() if line.startswith(_MDE_MARKER) else line for line in lines]
    return "\n".join(out) + "\n"


def with_overrides(scenario: Scenario, *, frames: int | None = None, seed: int | None = None,
                   width: int | None = None, height: int | None = None) -> Scenario:
    """The scenario with frame count, seed or image size replaced.

    A new size scales the intrinsics (same field of view) and the trajectory's pixel margin.
    """
    out = scenario
    if frames is not None:
        if frames <= 0:
            raise ScenarioError(f"--frames: must be > 0, got {frames}")
        out = dataclasses.replace(out, frames=frames)
    if seed is not None:
        if seed < 0:
            raise ScenarioError(f"--seed: must be >= 0, got {seed}")
        out = dataclasses.replace(out, seed=seed)
    if width is not None or height is not None:
        c = out.camera
        w, h = width or c.width, height or c.height
        sx, sy = w / c.width, h / c.height
        out = dataclasses.replace(out, camera=dataclasses.replace(
            c, width=w, height=h, fx=c.fx * sx, fy=c.fy * sy,
            cx=(c.cx + 0.5) * sx - 0.5, cy=(c.cy + 0.5) * sy - 0.5),
            trajectory=dataclasses.replace(out.trajectory, margin_px=out.trajectory.margin_px * min(sx, sy)))
    return out


def default_scenario() -> Scenario:
    """The bundled default scenario (``default_scenario.toml``)."""
    return load_scenario(None)
