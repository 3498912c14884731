"""What a recording is, apart from its frames: ``meta.json``, the format version and the error type.

``RecordingMeta`` is the data constant over a recording; ``meta_to_json`` / ``meta_from_json`` (with
``camera_to_json`` / ``camera_from_json``) are its ``meta.json`` form, checked field by field on
reading. ``RecordingError``, ``FORMAT_VERSION`` and ``PARTIAL_SUFFIX`` are shared by the reader
(``recording``) and the writer (``recording_writer``); import them all from ``kinedepth_viz.io.recording.reader``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np

from ...core.camera import PinholeCamera
from ...core.limits import DEPTH_UNIT_RANGE_M, FPS_RANGE_HZ, check_frame_count, check_image_size, check_range

FORMAT_VERSION = 1
"""The ``format_version`` the writer writes and the only one the reader reads."""
PARTIAL_SUFFIX = ".partial"

FALLBACK_FPS = 30.0
"""The frame rate assumed where a source gives none (or an unusable one), Hz."""


class RecordingError(ValueError):
    """A recording on disk, or a frame given to the writer, is not valid (one-line message)."""


class FrameError(RecordingError):
    """One frame of a recording cannot be used (a file missing, damaged, of another size, or no finite
    relative depth); the other frames can. Readers skip it (``bad_frames``); the message is one line."""

    def __init__(self, path: Path | str, index: int, field: str, reason: str) -> None:
        self.path, self.index, self.field = str(path), int(index), field
        self.reason = " ".join(str(reason).split())
        super().__init__(f"{self.path}: {self.line}")

    @property
    def line(self) -> str:
        """``frame N: <field>: <reason>``, without the recording's path."""
        return f"frame {self.index}: {self.field}: {self.reason}"


def meta_error(path: Path | str, where: str, reason: str) -> RecordingError:
    return RecordingError(f"{path}: {where}: {reason}".replace("\n", " "))


@dataclasses.dataclass(frozen=True)
class RecordingMeta:
    """What is constant over a recording (stored in ``meta.json``)."""

    camera: PinholeCamera
    """K, width, height, T_cam_base: one fixed camera for the whole recording."""
    fps: float
    """Nominal frame rate in Hz (replay speed); the true times are the frames' ``t``."""
    joint_names: tuple[str, ...]
    """Actuated joint order of ``Frame.q``."""
    robot: str
    """"panda" (the example-robot-data Panda) or a URDF path."""
    keypoints_toml: str
    """The keypoint spec file's text, so a recording is self-contained."""
    seg_labels: dict[int, str]
    """Segmentation id -> name (0 = "background", link names, "table", ...)."""
    has_rel: bool
    """Every frame has ``depth_rel``."""
    has_gt: bool
    """Every frame has ``depth_gt_m``."""
    has_seg: bool
    """Every frame has ``seg``."""
    scenario_toml: str | None = None
    """The scenario that generated the recording (simulator), verbatim."""
    source: str = ""
    """Free text, e.g. the command that made it."""
    format_version: int = FORMAT_VERSION
    """Format version of the files (the writer always writes ``FORMAT_VERSION``)."""
    num_frames: int = 0
    """Number of frames (set by the writer at close; ignored when given to the writer)."""

    def __post_init__(self) -> None:
        if not isinstance(self.camera, PinholeCamera):
            raise TypeError(f"camera must be a PinholeCamera, got {type(self.camera).__name__}")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be finite and > 0, got {self.fps}")
        check_range(self.fps, FPS_RANGE_HZ, "fps", " Hz")
        names = tuple(self.joint_names)
        if not all(isinstance(n, str) for n in names):
            raise ValueError("joint_names must be strings")
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"joint_names: {', '.join(map(repr, dupes))} given more than once")
        labels = {int(k): str(v) for k, v in dict(self.seg_labels).items()}
        if any(not 0 <= k <= 65535 for k in labels):
            raise ValueError("seg_labels ids must lie in 0..65535")
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "seg_labels", labels)
        object.__setattr__(self, "num_frames", int(self.num_frames))


def joint_permutation(have: tuple[str, ...], want: tuple[str, ...], where: str) -> np.ndarray:
    """Indices ``idx`` with ``q_want = q_have[idx]``: a recording's joints (``have``) by name in a robot's
    actuated order (``want``). Raises RecordingError "<where>: unknown/missing joint ..." (one line)."""
    have, want = tuple(have), tuple(want)
    unknown = [n for n in have if n not in want]
    missing = [n for n in want if n not in have]
    problems = []
    if unknown:
        problems.append(f"{', '.join(map(repr, unknown))} not actuated joint(s) of the robot")
    if missing:
        problems.append(f"the robot's joint(s) {', '.join(map(repr, missing))} missing")
    if problems:
        raise RecordingError(f"{where}: {'; '.join(problems)} (the robot's actuated joints: {', '.join(want)})")
    return np.array([have.index(n) for n in want], dtype=np.intp)


# ----------------------------------------------------------------------------- JSON of the metadata
def camera_to_json(camera: PinholeCamera) -> dict[str, Any]:
    """A camera as a JSON-able dict (float64 survives JSON exactly)."""
    return {
        "K": camera.K.tolist(),
        "width": camera.width,
        "height": camera.height,
        "T_cam_base": camera.T_cam_base.tolist(),
    }


def camera_from_json(d: dict[str, Any]) -> PinholeCamera:
    """Inverse of ``camera_to_json``. Raises ValueError (with the field name) on bad content."""
    for key in ("K", "width", "height", "T_cam_base"):
        if key not in d:
            raise ValueError(f"camera.{key}: missing")
    for key, shape in (("K", (3, 3)), ("T_cam_base", (4, 4))):
        try:
            arr = np.asarray(d[key], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"camera.{key}: not a numeric matrix") from None
        if arr.shape != shape:
            raise ValueError(f"camera.{key}: expected shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(
                f"camera.{key}: not finite ({', '.join(str(v) for v in arr.ravel() if not np.isfinite(v))})"
            )
    K = np.asarray(d["K"], dtype=np.float64)
    if not (K[1, 0] == K[2, 0] == K[2, 1] == 0 and K[2, 2] == 1):
        raise ValueError(f"camera.K: not a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    for key in ("width", "height"):
        if not isinstance(d[key], int) or isinstance(d[key], bool):
            raise ValueError(f"camera.{key}: expected an integer, got {d[key]!r}")
    check_image_size(d["width"], d["height"], "camera")
    try:
        return PinholeCamera(
            K=np.asarray(d["K"], float),
            width=d["width"],
            height=d["height"],
            T_cam_base=np.asarray(d["T_cam_base"], float),
        )
    except ValueError as e:
        raise ValueError(f"camera: {e}") from None


def meta_to_json(meta: RecordingMeta, *, num_frames: int | None, encoding: dict[str, Any]) -> dict[str, Any]:
    """The ``meta.json`` content. ``num_frames`` None marks a recording still being written."""
    return {
        "format": "kinedepth-viz-recording",
        "format_version": FORMAT_VERSION,
        "num_frames": num_frames,
        "fps": meta.fps,
        "camera": camera_to_json(meta.camera),
        "robot": meta.robot,
        "joint_names": list(meta.joint_names),
        "keypoints_toml": meta.keypoints_toml,
        "seg_labels": {str(k): v for k, v in sorted(meta.seg_labels.items())},
        "has_rel": meta.has_rel,
        "has_gt": meta.has_gt,
        "has_seg": meta.has_seg,
        "scenario_toml": meta.scenario_toml,
        "source": meta.source,
        "encoding": encoding,
    }


def get_field(d: dict[str, Any], key: str, types: type | tuple[type, ...], *, optional: bool = False) -> Any:
    """d[key] checked against ``types`` (a JSON bool is not accepted as a number)."""
    if d.get(key) is None:
        if optional:
            return None
        raise ValueError(f"{key}: missing")
    v, allowed = d[key], types if isinstance(types, tuple) else (types,)
    if not isinstance(v, allowed) or (isinstance(v, bool) and bool not in allowed):
        raise ValueError(f"{key}: expected {' or '.join(t.__name__ for t in allowed)}, got {v!r:.40}")
    return v


def meta_from_json(d: Any) -> tuple[RecordingMeta, dict[str, Any]]:
    """Parse ``meta.json`` content. Returns (meta, encoding). Raises ValueError "<field>: <reason>"."""
    if not isinstance(d, dict):
        raise ValueError("top level: expected a JSON object")
    version = get_field(d, "format_version", int)
    if version != FORMAT_VERSION:
        raise ValueError(f"format_version: unsupported version {version} (this kinedepth-viz reads {FORMAT_VERSION})")
    num_frames = get_field(d, "num_frames", int, optional=True)
    if num_frames is None:
        raise ValueError("num_frames: missing (the recording was never closed: an interrupted write?)")
    if num_frames < 0:
        raise ValueError(f"num_frames: negative ({num_frames})")
    check_frame_count(num_frames, "num_frames")
    fps = float(get_field(d, "fps", (int, float)))
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: must be finite and > 0, got {fps}")
    check_range(fps, FPS_RANGE_HZ, "fps", " Hz")
    camera = camera_from_json(get_field(d, "camera", dict))
    names = get_field(d, "joint_names", list)
    if not all(isinstance(n, str) for n in names):
        raise ValueError("joint_names: expected a list of strings")
    labels_raw = get_field(d, "seg_labels", dict)
    try:
        labels = {int(k): str(v) for k, v in labels_raw.items()}
    except ValueError:
        raise ValueError("seg_labels: keys must be integer ids") from None
    encoding = get_field(d, "encoding", dict)
    if encoding.get("rgb") not in ("png", "jpeg"):
        raise ValueError(f"encoding.rgb: expected 'png' or 'jpeg', got {encoding.get('rgb')!r}")
    unit = encoding.get("depth_gt_unit_m")
    if not (isinstance(unit, (int, float)) and not isinstance(unit, bool) and unit > 0):
        raise ValueError(f"encoding.depth_gt_unit_m: expected a positive number, got {unit!r}")
    check_range(unit, DEPTH_UNIT_RANGE_M, "encoding.depth_gt_unit_m", " m")
    meta = RecordingMeta(
        camera=camera,
        fps=fps,
        joint_names=tuple(names),
        robot=get_field(d, "robot", str),
        keypoints_toml=get_field(d, "keypoints_toml", str),
        seg_labels=labels,
        has_rel=get_field(d, "has_rel", bool),
        has_gt=get_field(d, "has_gt", bool),
        has_seg=get_field(d, "has_seg", bool),
        scenario_toml=get_field(d, "scenario_toml", str, optional=True),
        source=get_field(d, "source", str),
        format_version=version,
        num_frames=num_frames,
    )
    return meta, encoding
