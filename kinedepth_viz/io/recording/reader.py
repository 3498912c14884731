"""The recording format: the FrameSource for replay, written by the simulator, read by app and eval.

A recording is a directory (schema and measured sizes: ``demo_data/README.md``)::

    meta.json            format_version, camera, fps, robot, keypoint spec text, labels, flags, num_frames
    joints.npz           t (T,) float64 s, q (T, J) float64: the whole trajectory, read at open
    rgb/000000.png       (H, W, 3) uint8, lossless PNG (or .jpg when written with rgb_format="jpeg")
    depth_rel/000000.npz float16 bits, row-differenced, zigzag, byte-split (or float32): ``recording_codecs``
    depth_gt/000000.png  uint16 in units of depth_gt_unit_m (default 0.1 mm), 0 = no surface
    seg/000000.png       uint8 (or uint16 when an id exceeds 255) segmentation ids

Reading is lazy: ``Recording.open`` reads only ``meta.json`` and ``joints.npz`` and lists the stream
folders; ``recording[i]`` decodes frame i alone, each file's declared size checked from its header
first. Nothing is unpickled. Every problem found is a one-line ``RecordingError`` naming the path, the
frame and the field; one frame's (``FrameError``) spoils that frame only (``bad_frames``). ``q``
follows a robot's joint order once ``use_joint_order`` (or ``align_joint_order``) matched it by name.
Writing goes into ``<path>.partial/`` and becomes ``<path>`` by a rename at close, so a half-written
recording never looks complete.

Layout of the code: this module holds the lazy reader ``Recording``; ``RecordingMeta``, its
``meta.json`` (de)serialisation, ``RecordingError`` and ``FORMAT_VERSION`` live in ``recording_meta``,
``RecordingWriter`` in ``recording_writer``, the per-stream codecs in ``recording_codecs``. Every name
is still importable from here.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ...core.camera import PinholeCamera
from ...core.types import Frame

# The per-stream codecs live in recording_codecs; their old private names stay importable from
# here (app.session's fast frame reader and the tests use them).
from .codecs import decode_depth_gt, decode_image, decode_rel, frame_name, stream_files

# RecordingMeta, its JSON and the shared format definitions live in recording_meta, the writer in
# recording_writer; everything stays importable from here (the tests use some private names).
from .meta import PARTIAL_SUFFIX, FrameError, RecordingError, joint_permutation, meta_error, meta_from_json

_LEAVES = "a link that leaves the recording; a recording reads only its own files"


# ----------------------------------------------------------------------------- reading
class Recording:
    """A recording on disk, opened for lazy random access (a FrameSource: ``len``, ``[i]``, ``meta.fps``).

    Only ``meta.json`` and ``joints.npz`` are read at open; a frame's files are read by ``[i]``.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._enc: dict[str, Any] = {}
        self._name = name = str(path)  # errors quote the path as the caller wrote it
        if self.path.name.endswith(PARTIAL_SUFFIX):
            raise meta_error(
                name,
                "path",
                f"'*{PARTIAL_SUFFIX}' is a recording being written or left by an interrupted write; it is never opened "
                "(one left by serve-live --record: serve --data it --recover)",
            )
        if not self.path.exists():
            hint = " (an unfinished write exists next to it: *.partial)" if self._partial().exists() else ""
            raise meta_error(name, "path", f"not found{hint}")
        if not self.path.is_dir():
            raise meta_error(name, "path", "not a directory (a recording is a directory with meta.json)")
        self._root = self.path.resolve()
        meta_path = self._own("meta.json", "meta.json")
        if not meta_path.is_file():
            raise meta_error(name, "meta.json", "missing (not a recording)")
        try:
            raw = json.loads(meta_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise meta_error(name, "meta.json", f"invalid JSON: {e}") from None
        except (OSError, UnicodeDecodeError) as e:
            raise meta_error(name, "meta.json", f"unreadable: {e}") from None
        try:
            self.meta, self._enc = meta_from_json(raw)
        except ValueError as e:
            raise meta_error(name, "meta.json", str(e)) from None
        self._t, self._q = self._read_joints(name)
        self._streams = stream_files(
            self.meta.has_rel, self.meta.has_gt, self.meta.has_seg, ".png" if self._enc["rgb"] == "png" else ".jpg"
        )
        self._check_files(name)

    @staticmethod
    def open(path: str | os.PathLike[str]) -> Recording:
        """Open and validate a recording. Raises RecordingError("<path>: <field>: <reason>")."""
        return Recording(path)

    def _partial(self) -> Path:
        return self.path.with_name(self.path.name + PARTIAL_SUFFIX)

    def _leaves(self, rel: str) -> bool:
        """Whether ``path / rel`` resolves outside the recording (a link out of it): a recording is a
        closed world, and reading a file it points at elsewhere could leak that file's content."""
        return not (self.path / rel).resolve().is_relative_to(self._root)

    def _own(self, rel: str, where: str, field: str | None = None) -> Path:
        """``path / rel``, refused (RecordingError) if it leaves the recording (``_leaves``)."""
        if self._leaves(rel):
            what = f"{field}: {rel} is" if field else "is"
            raise meta_error(self._name, where, f"{what} {_LEAVES}")
        return self.path / rel

    def _read_joints(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        n, names = self.meta.num_frames, self.meta.joint_names
        joints = self._own("joints.npz", "joints.npz")
        try:
            with np.load(joints, allow_pickle=False) as z:
                t, q = z["t"], z["q"]
        except FileNotFoundError:
            raise meta_error(name, "joints.npz", "missing") from None
        except KeyError as e:
            raise meta_error(name, "joints.npz", f"no array {e}") from None
        except Exception as e:  # zipfile/zlib/np.load raise a variety of types on damaged files
            raise meta_error(name, "joints.npz", f"corrupt ({type(e).__name__}: {e})") from None
        if t.shape != (n,) or not np.issubdtype(t.dtype, np.floating):
            raise meta_error(name, "joints.npz", f"t: expected ({n},) float, got {t.shape} {t.dtype} (num_frames={n})")
        if q.shape != (n, len(names)) or not np.issubdtype(q.dtype, np.floating):
            raise meta_error(
                name,
                "joints.npz",
                f"q: expected ({n}, {len(names)}) float for num_frames={n} and "
                f"{len(names)} joint_names, got {q.shape} {q.dtype}",
            )
        bad_t = np.flatnonzero(~np.isfinite(t))
        if bad_t.size:
            raise meta_error(name, f"frame {bad_t[0]}", f"t: not finite ({t[bad_t[0]]})")
        back = np.flatnonzero(np.diff(t) < 0)
        if back.size:
            raise meta_error(
                name, f"frame {back[0] + 1}", f"t: {t[back[0] + 1]} s before previous frame's {t[back[0]]} s"
            )
        bad_q = np.argwhere(~np.isfinite(q))
        if bad_q.size:
            i, j = bad_q[0]
            raise meta_error(name, f"frame {i}", f"q: joint {names[j]} is {q[i, j]}")
        return t.astype(np.float64), q.astype(np.float64)

    def _check_files(self, name: str) -> None:
        """Each stream folder holds exactly frames 0..T-1 (listing only; no frame file is read)."""
        n = self.meta.num_frames
        for stream, ext in self._streams.items():
            folder = self._own(stream, stream)
            present = {f for f in os.listdir(folder) if not f.startswith(".")} if folder.is_dir() else set()
            expected = {frame_name(i, ext) for i in range(n)}
            missing, extra = sorted(expected - present), sorted(present - expected)
            if missing:
                raise meta_error(
                    name,
                    stream,
                    f"{len(expected) - len(missing)} of num_frames={n} frame files present "
                    f"(first missing: frame {int(missing[0][:6])}, {stream}/{missing[0]})",
                )
            if extra:
                raise meta_error(
                    name, stream, f"{len(present)} files for num_frames={n} (unexpected {stream}/{extra[0]})"
                )

    # --------------------------------------------------------------- FrameSource
    def __len__(self) -> int:
        return self.meta.num_frames

    @property
    def camera(self) -> PinholeCamera:
        """The recording's camera (``meta.camera``)."""
        return self.meta.camera

    def __getitem__(self, i: int) -> Frame:
        """Load and validate frame ``i`` (negative counts from the end).

        Raises:
            IndexError: ``i`` out of range. FrameError: this frame's files cannot be used.
        """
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
            rel = f"{stream}/{frame_name(i, ext)}"
            if self._leaves(rel):  # a frame file linked out of the recording: this frame is unusable
                raise FrameError(self._name, i, stream, f"{rel} is {_LEAVES}")
            try:
                data = (self.path / rel).read_bytes()
                if stream == "depth_rel":
                    arr = decode_rel(data, (h, w))
                else:
                    arr = decode_image(data, ext, stream, (w, h))
            except OSError as e:
                raise FrameError(self._name, i, stream, f"unreadable ({e.strerror or e})") from None
            except Exception as e:  # npz/zlib/cv2 failures: a damaged file
                reason = str(e) if isinstance(e, ValueError) else f"corrupt ({type(e).__name__}: {e})"
                raise FrameError(self._name, i, stream, reason) from None
            want = (h, w, 3) if stream == "rgb" else (h, w)
            dtypes = {
                "rgb": (np.uint8,),
                "depth_gt": (np.uint16,),
                "seg": (np.uint8, np.uint16),
                "depth_rel": (np.float32,),
            }[stream]
            if arr.shape != want:
                got = f"{arr.shape[1]}x{arr.shape[0]}" + (f"x{arr.shape[2]}" if arr.ndim == 3 else "")
                exp = f"{w}x{h}" + ("x3" if stream == "rgb" else "")
                raise FrameError(self._name, i, stream, f"size {got}, expected {exp}")
            if arr.dtype not in dtypes:
                exp = " or ".join(np.dtype(d).name for d in dtypes)
                raise FrameError(self._name, i, stream, f"dtype {arr.dtype}, expected {exp}")
            if stream == "depth_rel" and not np.isfinite(arr).any():
                raise FrameError(self._name, i, stream, "no finite value (every pixel NaN or infinite)")
            arrays[stream] = arr
        gt = None
        if "depth_gt" in arrays:
            code = arrays["depth_gt"]
            gt = decode_depth_gt(code, self._enc["depth_gt_unit_m"])
        return Frame(
            index=i,
            t=float(self._t[i]),
            rgb=cv2.cvtColor(arrays["rgb"], cv2.COLOR_BGR2RGB),
            q=self._q[i].copy(),
            camera=cam,
            depth_rel=arrays.get("depth_rel"),
            depth_gt_m=gt,
            seg=arrays["seg"].astype(np.int32) if "seg" in arrays else None,
        )

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def use_joint_order(self, names: Sequence[str]) -> None:
        """From now on give ``q`` (frames, ``joint_trajectory``) in the order ``names``, a robot's actuated
        joints, matched by name to ``meta.json`` ``joint_names`` (``meta.joint_names`` becomes ``names``).

        Raises:
            RecordingError: a name of the recording is not one of ``names`` or one of ``names`` is missing.
        """
        idx = joint_permutation(self.meta.joint_names, tuple(names), f"{self._name}: meta.json joint_names")
        self._q = self._q[:, idx]
        self.meta = dataclasses.replace(self.meta, joint_names=tuple(names))

    def joint_trajectory(self) -> np.ndarray:
        """(T, J) float64 joint angles of all frames, without reading any image."""
        return self._q.copy()

    def timestamps(self) -> np.ndarray:
        """(T,) float64 frame times in seconds."""
        return self._t.copy()

    def __repr__(self) -> str:
        c = self.meta.camera
        return f"Recording({str(self.path)!r}, {len(self)} frames, {c.width}x{c.height} @ {self.meta.fps:g} fps)"


def align_joint_order(source: Any, names: Sequence[str], label: str) -> None:
    """Make ``source`` (a FrameSource) give q in a robot's actuated order ``names``.

    A source with ``use_joint_order`` (``Recording``, ``io.live.RelativeDepthSource``) reorders by name;
    any other must already be in that order. Raises RecordingError naming ``label`` and the joints.
    """
    use = getattr(source, "use_joint_order", None)
    if use is not None:
        use(names)
        return
    have = tuple(source.meta.joint_names)
    idx = joint_permutation(have, tuple(names), f"{label}: joint_names")
    if not np.array_equal(idx, np.arange(len(idx))):
        raise RecordingError(f"{label}: joint_names: in another order than the robot's, and this source cannot reorder")
