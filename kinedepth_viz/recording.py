"""The recording format: the FrameSource for replay, written by the simulator, read by app and eval.

A recording is a directory (schema and measured sizes: ``demo_data/README.md``)::

    meta.json            format_version, camera, fps, robot, keypoint spec text, labels, flags, num_frames
    joints.npz           t (T,) float64 s, q (T, J) float64: the whole trajectory, read at open
    rgb/000000.png       (H, W, 3) uint8, lossless PNG (or .jpg when written with rgb_format="jpeg")
    depth_rel/000000.npz float16 bits, row-differenced, zigzag, byte-split (or float32): ``recording_codecs``
    depth_gt/000000.png  uint16 in units of depth_gt_unit_m (default 0.1 mm), 0 = no surface
    seg/000000.png       uint8 (or uint16 when an id exceeds 255) segmentation ids

Reading is lazy: ``Recording.open`` reads only ``meta.json`` and ``joints.npz`` and lists the stream
folders; ``recording[i]`` decodes frame i alone. Nothing is unpickled. Every problem found is a
one-line ``RecordingError`` naming the path, the frame and the field. Writing goes into
``<path>.partial/`` and becomes ``<path>`` by a rename at close, so a half-written recording never
looks complete.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from .camera import PinholeCamera
from .types import Frame

# The per-stream codecs live in recording_codecs; their old private names stay importable from
# here (app.session's fast frame reader and the tests use them).
from .recording_codecs import decode_depth_gt as _decode_depth_gt
from .recording_codecs import decode_image as _decode_image
from .recording_codecs import decode_rel as _decode_rel
from .recording_codecs import encode_depth_gt as _encode_depth_gt
from .recording_codecs import encode_png as _png
from .recording_codecs import encode_rel as _encode_rel
from .recording_codecs import encode_rgb as _encode_rgb
from .recording_codecs import encode_seg as _encode_seg
from .recording_codecs import frame_name as _frame_name
from .recording_codecs import stream_files as _stream_files

FORMAT_VERSION = 1
"""The ``format_version`` this module writes and the only one it reads."""
PARTIAL_SUFFIX = ".partial"


class RecordingError(ValueError):
    """A recording on disk, or a frame given to the writer, is not valid (one-line message)."""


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
        names = tuple(self.joint_names)
        if not all(isinstance(n, str) for n in names):
            raise ValueError("joint_names must be strings")
        labels = {int(k): str(v) for k, v in dict(self.seg_labels).items()}
        if any(not 0 <= k <= 65535 for k in labels):
            raise ValueError("seg_labels ids must lie in 0..65535")
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "seg_labels", labels)
        object.__setattr__(self, "num_frames", int(self.num_frames))


# ----------------------------------------------------------------------------- JSON of the metadata
def camera_to_json(camera: PinholeCamera) -> dict[str, Any]:
    """A camera as a JSON-able dict (float64 survives JSON exactly)."""
    return {"K": camera.K.tolist(), "width": camera.width, "height": camera.height,
            "T_cam_base": camera.T_cam_base.tolist()}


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
    for key in ("width", "height"):
        if not isinstance(d[key], int) or isinstance(d[key], bool):
            raise ValueError(f"camera.{key}: expected an integer, got {d[key]!r}")
    try:
        return PinholeCamera(K=np.asarray(d["K"], float), width=d["width"], height=d["height"],
                             T_cam_base=np.asarray(d["T_cam_base"], float))
    except ValueError as e:
        raise ValueError(f"camera: {e}") from None


def meta_to_json(meta: RecordingMeta, *, num_frames: int | None, encoding: dict[str, Any]) -> dict[str, Any]:
    """The ``meta.json`` content. ``num_frames`` None marks a recording still being written."""
    return {
        "format": "kinedepth-viz-recording", "format_version": FORMAT_VERSION, "num_frames": num_frames,
        "fps": meta.fps, "camera": camera_to_json(meta.camera), "robot": meta.robot,
        "joint_names": list(meta.joint_names), "keypoints_toml": meta.keypoints_toml,
        "seg_labels": {str(k): v for k, v in sorted(meta.seg_labels.items())},
        "has_rel": meta.has_rel, "has_gt": meta.has_gt, "has_seg": meta.has_seg,
        "scenario_toml": meta.scenario_toml, "source": meta.source, "encoding": encoding,
    }


def _get(d: dict[str, Any], key: str, types: type | tuple[type, ...], *, optional: bool = False) -> Any:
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
    version = _get(d, "format_version", int)
    if version != FORMAT_VERSION:
        raise ValueError(f"format_version: unsupported version {version} (this kinedepth-viz reads {FORMAT_VERSION})")
    num_frames = _get(d, "num_frames", int, optional=True)
    if num_frames is None:
        raise ValueError("num_frames: missing (the recording was never closed: an interrupted write?)")
    if num_frames < 0:
        raise ValueError(f"num_frames: negative ({num_frames})")
    fps = float(_get(d, "fps", (int, float)))
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: must be finite and > 0, got {fps}")
    camera = camera_from_json(_get(d, "camera", dict))
    names = _get(d, "joint_names", list)
    if not all(isinstance(n, str) for n in names):
        raise ValueError("joint_names: expected a list of strings")
    labels_raw = _get(d, "seg_labels", dict)
    try:
        labels = {int(k): str(v) for k, v in labels_raw.items()}
    except ValueError:
        raise ValueError("seg_labels: keys must be integer ids") from None
    encoding = _get(d, "encoding", dict)
    if encoding.get("rgb") not in ("png", "jpeg"):
        raise ValueError(f"encoding.rgb: expected 'png' or 'jpeg', got {encoding.get('rgb')!r}")
    unit = encoding.get("depth_gt_unit_m")
    if not (isinstance(unit, (int, float)) and not isinstance(unit, bool) and unit > 0):
        raise ValueError(f"encoding.depth_gt_unit_m: expected a positive number, got {unit!r}")
    meta = RecordingMeta(
        camera=camera, fps=fps, joint_names=tuple(names), robot=_get(d, "robot", str),
        keypoints_toml=_get(d, "keypoints_toml", str), seg_labels=labels,
        has_rel=_get(d, "has_rel", bool), has_gt=_get(d, "has_gt", bool), has_seg=_get(d, "has_seg", bool),
        scenario_toml=_get(d, "scenario_toml", str, optional=True), source=_get(d, "source", str),
        format_version=version, num_frames=num_frames,
    )
    return meta, encoding


# ----------------------------------------------------------------------------- reading
def _fail(path: Path | str, where: str, reason: str) -> RecordingError:
    return RecordingError(f"{path}: {where}: {reason}".replace("\n", " "))


class Recording:
    """A recording on disk, opened for lazy random access (a FrameSource: ``len``, ``[i]``, ``meta.fps``).

    Only ``meta.json`` and ``joints.npz`` are read at open; a frame's files are read by ``[i]``.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._enc: dict[str, Any] = {}
        self._name = name = str(path)  # errors quote the path as the caller wrote it
        if self.path.name.endswith(PARTIAL_SUFFIX):
            raise _fail(name, "path", f"'*{PARTIAL_SUFFIX}' is a recording being written or left by an "
                        "interrupted write; it is never opened")
        if not self.path.exists():
            hint = " (an unfinished write exists next to it: *.partial)" if self._partial().exists() else ""
            raise _fail(name, "path", f"not found{hint}")
        if not self.path.is_dir():
            raise _fail(name, "path", "not a directory (a recording is a directory with meta.json)")
        meta_path = self.path / "meta.json"
        if not meta_path.is_file():
            raise _fail(name, "meta.json", "missing (not a recording)")
        try:
            raw = json.loads(meta_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise _fail(name, "meta.json", f"invalid JSON: {e}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise _fail(name, "meta.json", f"unreadable: {e}") from None
        try:
            self.meta, self._enc = meta_from_json(raw)
        except ValueError as e:
            raise _fail(name, "meta.json", str(e)) from None
        self._t, self._q = self._read_joints(name)
        self._streams = _stream_files(self.meta.has_rel, self.meta.has_gt, self.meta.has_seg,
                                      ".png" if self._enc["rgb"] == "png" else ".jpg")
        self._check_files(name)

    @staticmethod
    def open(path: str | os.PathLike[str]) -> Recording:
        """Open and validate a recording. Raises RecordingError("<path>: <field>: <reason>")."""
        return Recording(path)

    def _partial(self) -> Path:
        return self.path.with_name(self.path.name + PARTIAL_SUFFIX)

    def _read_joints(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        n, names = self.meta.num_frames, self.meta.joint_names
        try:
            with np.load(self.path / "joints.npz", allow_pickle=False) as z:
                t, q = z["t"], z["q"]
        except FileNotFoundError:
            raise _fail(name, "joints.npz", "missing") from None
        except KeyError as e:
            raise _fail(name, "joints.npz", f"no array {e}") from None
        except Exception as e:  # zipfile/zlib/np.load raise a variety of types on damaged files
            raise _fail(name, "joints.npz", f"corrupt ({type(e).__name__}: {e})") from None
        if t.shape != (n,) or not np.issubdtype(t.dtype, np.floating):
            raise _fail(name, "joints.npz", f"t: expected ({n},) float, got {t.shape} {t.dtype} (num_frames={n})")
        if q.shape != (n, len(names)) or not np.issubdtype(q.dtype, np.floating):
            raise _fail(name, "joints.npz", f"q: expected ({n}, {len(names)}) float for num_frames={n} and "
                        f"{len(names)} joint_names, got {q.shape} {q.dtype}")
        bad_t = np.flatnonzero(~np.isfinite(t))
        if bad_t.size:
            raise _fail(name, f"frame {bad_t[0]}", f"t: not finite ({t[bad_t[0]]})")
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            raise _fail(name, f"frame {back[0] + 1}", f"t: {t[back[0] + 1]} s before previous frame's {t[back[0]]} s")
        bad_q = np.argwhere(~np.isfinite(q))
        if bad_q.size:
            i, j = bad_q[0]
            raise _fail(name, f"frame {i}", f"q: joint {names[j]} is {q[i, j]}")
        return t.astype(np.float64), q.astype(np.float64)

    def _check_files(self, name: str) -> None:
        """Each stream folder holds exactly frames 0..T-1 (listing only; no frame file is read)."""
        n = self.meta.num_frames
        for stream, ext in self._streams.items():
            folder = self.path / stream
            present = {f for f in os.listdir(folder) if not f.startswith(".")} if folder.is_dir() else set()
            expected = {_frame_name(i, ext) for i in range(n)}
            missing, extra = sorted(expected - present), sorted(present - expected)
            if missing:
                raise _fail(name, stream, f"{len(expected) - len(missing)} of num_frames={n} frame files present "
                            f"(first missing: frame {int(missing[0][:6])}, {stream}/{missing[0]})")
            if extra:
                raise _fail(name, stream, f"{len(present)} files for num_frames={n} "
                            f"(unexpected {stream}/{extra[0]})")

    # --------------------------------------------------------------- FrameSource
    def __len__(self) -> int:
        return self.meta.num_frames

    @property
    def camera(self) -> PinholeCamera:
        """The recording's camera (``meta.camera``)."""
        return self.meta.camera

    def __getitem__(self, i: int) -> Frame:
        """Load and validate frame ``i`` (negative counts from the end). Raises IndexError, RecordingError."""
        return self.read(i)

    def read(self, i: int, *, streams: Iterable[str] | None = None) -> Frame:
        """Frame ``i`` with only ``streams`` decoded (None: all; "rgb" is always read).

        A viewer that needs no ground truth skips the GT and segmentation PNGs, which cost about
        half of a full read at 640x480. Streams the recording lacks are ignored.
        """
        wanted = None if streams is None else {"rgb", *streams}
        n = len(self)
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"frame index must be an int, got {type(i).__name__}")
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for {n} frames")
        i = int(i) % n
        cam = self.meta.camera
        h, w = cam.height, cam.width
        arrays: dict[str, np.ndarray] = {}
        for stream, ext in self._streams.items():
            if wanted is not None and stream not in wanted:
                continue
            where = f"frame {i}"
            try:
                data = (self.path / stream / _frame_name(i, ext)).read_bytes()
                arr = _decode_rel(data) if stream == "depth_rel" else _decode_image(data, ext, stream)
            except OSError as e:
                raise _fail(self._name, where, f"{stream}: unreadable ({e.strerror or e})") from None
            except Exception as e:  # npz/zlib/cv2 failures: a damaged file
                raise _fail(self._name, where, f"{stream}: {e}" if isinstance(e, ValueError)
                            else f"{stream}: corrupt ({type(e).__name__}: {e})") from None
            want = (h, w, 3) if stream == "rgb" else (h, w)
            dtypes = {"rgb": (np.uint8,), "depth_gt": (np.uint16,), "seg": (np.uint8, np.uint16),
                      "depth_rel": (np.float32,)}[stream]
            if arr.shape != want:
                got = f"{arr.shape[1]}x{arr.shape[0]}" + (f"x{arr.shape[2]}" if arr.ndim == 3 else "")
                exp = f"{w}x{h}" + ("x3" if stream == "rgb" else "")
                raise _fail(self._name, where, f"{stream}: size {got}, expected {exp}")
            if arr.dtype not in dtypes:
                exp = " or ".join(np.dtype(d).name for d in dtypes)
                raise _fail(self._name, where, f"{stream}: dtype {arr.dtype}, expected {exp}")
            arrays[stream] = arr
        gt = None
        if "depth_gt" in arrays:
            code = arrays["depth_gt"]
            gt = _decode_depth_gt(code, self._enc["depth_gt_unit_m"])
        return Frame(
            index=i, t=float(self._t[i]), rgb=cv2.cvtColor(arrays["rgb"], cv2.COLOR_BGR2RGB), q=self._q[i].copy(),
            camera=cam, depth_rel=arrays.get("depth_rel"), depth_gt_m=gt,
            seg=arrays["seg"].astype(np.int32) if "seg" in arrays else None,
        )

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def joint_trajectory(self) -> np.ndarray:
        """(T, J) float64 joint angles of all frames, without reading any image."""
        return self._q.copy()

    def timestamps(self) -> np.ndarray:
        """(T,) float64 frame times in seconds."""
        return self._t.copy()

    def __repr__(self) -> str:
        c = self.meta.camera
        return f"Recording({str(self.path)!r}, {len(self)} frames, {c.width}x{c.height} @ {self.meta.fps:g} fps)"


# ----------------------------------------------------------------------------- writing
def _looks_like_recording(path: Path) -> bool:
    """An existing path that force=True may replace: a recording (has meta.json) or an empty folder."""
    return path.is_dir() and not path.is_symlink() and ((path / "meta.json").is_file() or not any(path.iterdir()))


class RecordingWriter:
    """Write a recording frame by frame into ``<path>.partial/``; ``close`` renames it to ``path``.

    Use as a context manager: an exception inside ``with`` removes the partial folder and leaves
    ``path`` as it was (absent, or the old recording when ``force=True``).

    Args:
        path: the recording folder to create.
        meta: constant data; ``meta.num_frames`` and ``meta.format_version`` are ignored.
        force: replace an existing recording at ``path``, only once the new one is complete. Even with
            force, a path that is not a recording (no meta.json, not empty) is never replaced.
        rgb_format: "png" (lossless, default: exact pixels for feature tracking) or "jpeg".
        jpeg_quality: 0..100, for ``rgb_format="jpeg"``.
        rel_precision: "float16" (relative error <= 2^-11, default) or "float32" (lossless).
        depth_gt_unit_m: ground-truth depth quantum; range is 0..65535 units (1e-4: 0.1 mm, 6.5535 m).
    """

    def __init__(self, path: str | os.PathLike[str], meta: RecordingMeta, *, force: bool = False,
                 rgb_format: Literal["png", "jpeg"] = "png", jpeg_quality: int = 95,
                 rel_precision: Literal["float16", "float32"] = "float16", depth_gt_unit_m: float = 1e-4) -> None:
        self.path = Path(path)
        self.meta = meta
        self.force = force
        if self.path.name.endswith(PARTIAL_SUFFIX):
            raise ValueError(f"{path}: a recording's name must not end in {PARTIAL_SUFFIX!r}")
        if rgb_format not in ("png", "jpeg") or rel_precision not in ("float16", "float32"):
            raise ValueError(f"rgb_format {rgb_format!r} / rel_precision {rel_precision!r} not supported")
        if not 0 <= jpeg_quality <= 100 or not depth_gt_unit_m > 0:
            raise ValueError("jpeg_quality must be in 0..100 and depth_gt_unit_m > 0")
        self._check_target()
        self._partial = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        if self._partial.exists():
            if not _looks_like_recording(self._partial):
                raise FileExistsError(f"{self._partial}: exists and is not a partial recording; remove it")
            shutil.rmtree(self._partial)  # left by an interrupted write: never a valid recording
        self._rgb_ext = ".png" if rgb_format == "png" else ".jpg"
        self._rgb_params = ([cv2.IMWRITE_PNG_COMPRESSION, 6] if rgb_format == "png"
                            else [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        self._rel_precision = rel_precision
        self._unit = float(depth_gt_unit_m)
        self._encoding = {"rgb": rgb_format, "jpeg_quality": int(jpeg_quality) if rgb_format == "jpeg" else None,
                          "depth_rel": f"npz {rel_precision}", "depth_gt_unit_m": self._unit, "seg": "png"}
        self._streams = _stream_files(meta.has_rel, meta.has_gt, meta.has_seg, self._rgb_ext)
        self._t: list[float] = []
        self._q: list[np.ndarray] = []
        self._closed = False
        for stream in self._streams:
            (self._partial / stream).mkdir(parents=True)
        # num_frames null until close: a partial folder renamed by hand still does not open.
        self._write_meta(None)

    def _check_target(self) -> None:
        if self.path.exists() or self.path.is_symlink():
            if not self.force:
                raise FileExistsError(f"{self.path}: exists (pass force=True to replace it)")
            if not _looks_like_recording(self.path):
                raise FileExistsError(f"{self.path}: exists and is not a recording; not replaced even with force")

    def _write_meta(self, num_frames: int | None) -> None:
        tmp = self._partial / "meta.json.tmp"
        text = json.dumps(meta_to_json(self.meta, num_frames=num_frames, encoding=self._encoding), indent=1)
        tmp.write_text(text + "\n", encoding="utf-8")
        os.replace(tmp, self._partial / "meta.json")

    @property
    def num_frames(self) -> int:
        """Frames appended so far."""
        return len(self._t)

    def append(self, frame: Frame) -> None:
        """Validate and write one frame (stored as frame ``num_frames``; ``frame.index`` is not kept).

        Raises:
            RecordingError: "<path>: frame <k>: <field>: <reason>" (camera differs from meta, q not
                finite or of the wrong length, t not finite or decreasing, a stream missing or extra
                with respect to meta's flags, depth out of range).
        """
        if self._closed:
            raise RuntimeError(f"{self.path}: writer is closed")
        k, meta, cam = self.num_frames, self.meta, self.meta.camera

        def fail(field: str, reason: str) -> RecordingError:
            return _fail(self.path, f"frame {k}", f"{field}: {reason}")

        fc = frame.camera
        if (fc.width, fc.height) != (cam.width, cam.height):
            raise fail("camera", f"size {fc.width}x{fc.height}, recording is {cam.width}x{cam.height}")
        same = np.allclose(fc.K, cam.K, rtol=0, atol=1e-9) and np.allclose(fc.T_cam_base, cam.T_cam_base, rtol=0, atol=1e-9)
        if not same:
            raise fail("camera", "K or T_cam_base differs from the recording's (fixed) camera")
        q = frame.q
        if q.shape != (len(meta.joint_names),):
            raise fail("q", f"{q.shape[0]} values for {len(meta.joint_names)} joint_names")
        bad = np.flatnonzero(~np.isfinite(q))
        if bad.size:
            raise fail("q", f"joint {meta.joint_names[bad[0]]} is {q[bad[0]]}")
        t = float(frame.t)
        if not math.isfinite(t):
            raise fail("t", f"not finite ({t})")
        if self._t and t < self._t[-1]:
            raise fail("t", f"{t} s before previous frame's {self._t[-1]} s")
        for field, flag in (("depth_rel", meta.has_rel), ("depth_gt_m", meta.has_gt), ("seg", meta.has_seg)):
            if (getattr(frame, field) is None) == flag:
                raise fail(field, "missing but meta says it is recorded" if flag
                           else "given but meta does not record it (set the has_* flag)")
        files = {"rgb": self._rgb(frame.rgb)}
        if meta.has_rel:
            files["depth_rel"] = _encode_rel(frame.depth_rel, self._rel_precision)
        if meta.has_gt:
            try:
                files["depth_gt"] = _encode_depth_gt(frame.depth_gt_m, self._unit)
            except ValueError as e:
                raise fail("depth_gt_m", str(e)) from None
        if meta.has_seg:
            try:
                files["seg"] = _encode_seg(frame.seg)
            except ValueError as e:
                raise fail("seg", str(e)) from None
        for stream, data in files.items():
            (self._partial / stream / _frame_name(k, self._streams[stream])).write_bytes(data)
        self._t.append(t)
        self._q.append(q.copy())

    def _rgb(self, rgb: np.ndarray) -> bytes:
        try:
            return _encode_rgb(rgb, self._rgb_ext, self._rgb_params)
        except ValueError as e:
            raise RecordingError(f"{self.path}: frame {self.num_frames}: rgb: {e}") from None

    def close(self) -> None:
        """Finish: write joints.npz and num_frames, then rename ``<path>.partial`` to ``path``.

        With force and an existing recording, the old one is renamed away, the new one renamed in,
        then the old one deleted, so ``path`` is never missing a complete recording for long.
        """
        if self._closed:
            return
        try:
            q = np.stack(self._q) if self._q else np.zeros((0, len(self.meta.joint_names)))
            np.savez_compressed(self._partial / "joints.npz", t=np.asarray(self._t, dtype=np.float64), q=q)
            self._write_meta(self.num_frames)  # last file written: marks the folder complete
            self._check_target()  # the path may have appeared while we wrote
        except BaseException:
            self.abort()
            raise
        self._closed = True
        if not (self.path.exists() or self.path.is_symlink()):
            os.rename(self._partial, self.path)
            return
        old = self.path.with_name(f"{self.path.name}.replaced-{os.getpid()}")
        os.rename(self.path, old)
        try:
            os.rename(self._partial, self.path)
        except BaseException:
            os.rename(old, self.path)
            raise
        shutil.rmtree(old)

    def abort(self) -> None:
        """Discard everything written; ``path`` is left untouched."""
        if not self._closed:
            self._closed = True
            shutil.rmtree(self._partial, ignore_errors=True)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
