"""Writing a recording: ``RecordingWriter`` validates each frame and writes it atomically.

Frames go into ``<path>.partial/``, which becomes ``<path>`` by a rename at close, so a half-written
recording never looks complete (layout: ``recording``'s docstring). Import it from
``kinedepth_viz.io.recording.reader``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from ...core.types import Frame
from ..outputs import OutputError, check_output, output_label, write_atomic
from .codecs import PNG_LEVEL, encode_depth_gt, encode_rel, encode_rgb, encode_seg, frame_name, stream_files
from .meta import PARTIAL_SUFFIX, RecordingError, RecordingMeta, meta_error, meta_to_json


def looks_like_recording(path: Path) -> bool:
    """An existing path that force=True may replace: a recording (has meta.json) or an empty folder."""
    return path.is_dir() and not path.is_symlink() and ((path / "meta.json").is_file() or not any(path.iterdir()))


def check_recording_target(
    path: str | os.PathLike[str],
    *,
    force: bool = False,
    flag: str | None = None,
    inputs: Mapping[str, str | os.PathLike[str] | None] | None = None,
) -> Path:
    """Where a new recording may go (``io.outputs.check_output`` with kind "tree"): not an input, not
    inside or around one, a writable folder; an existing recording only with ``force``, and never
    anything else (a file, a folder without meta.json). Call it before the work that fills the recording.

    Raises:
        OutputError: one line naming ``flag`` (or the path).
    """
    p = check_output(path, flag=flag, inputs=inputs, force=True, kind="tree")  # inputs, a writable folder
    if os.path.lexists(p) and not looks_like_recording(p):
        raise OutputError(f"{output_label(flag, path)}: exists and is not a recording; it is never replaced")
    return check_output(p, flag=flag, force=force, kind="tree")  # then: exists, but no --force


class RecordingWriter:
    """Write a recording frame by frame into ``<path>.partial/``; ``close`` renames it to ``path``.

    Use as a context manager: an exception inside ``with`` removes the partial folder and leaves
    ``path`` as it was (absent, or the old recording when ``force=True``).

    Args:
        path: the recording folder to create.
        meta: constant data; ``meta.num_frames`` and ``meta.format_version`` are ignored.
        force: replace an existing recording at ``path``, only once the new one is complete. Even with
            force, a path that is not a recording (no meta.json, not empty) is never replaced
            (``check_recording_target``, also called at close: the path may have appeared meanwhile).
        rgb_format: "png" (lossless, default: exact pixels for feature tracking) or "jpeg".
        jpeg_quality: 0..100, for ``rgb_format="jpeg"``.
        rel_precision: "float16" (relative error <= 2^-11, default) or "float32" (lossless).
        depth_gt_unit_m: ground-truth depth quantum; range is 0..65535 units (1e-4: 0.1 mm, 6.5535 m).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        meta: RecordingMeta,
        *,
        force: bool = False,
        rgb_format: Literal["png", "jpeg"] = "png",
        jpeg_quality: int = 95,
        rel_precision: Literal["float16", "float32"] = "float16",
        depth_gt_unit_m: float = 1e-4,
    ) -> None:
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
            if not looks_like_recording(self._partial):
                raise FileExistsError(f"{self._partial}: exists and is not a partial recording; remove it")
            shutil.rmtree(self._partial)  # left by an interrupted write: never a valid recording
        self._rgb_ext = ".png" if rgb_format == "png" else ".jpg"
        self._rgb_params = (
            [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL]
            if rgb_format == "png"
            else [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
        )
        self._rel_precision = rel_precision
        self._unit = float(depth_gt_unit_m)
        self._encoding = {
            "rgb": rgb_format,
            "jpeg_quality": int(jpeg_quality) if rgb_format == "jpeg" else None,
            "depth_rel": f"npz {rel_precision}",
            "depth_gt_unit_m": self._unit,
            "seg": "png",
        }
        self._streams = stream_files(meta.has_rel, meta.has_gt, meta.has_seg, self._rgb_ext)
        self._t: list[float] = []
        self._q: list[np.ndarray] = []
        self._closed = False
        for stream in self._streams:
            (self._partial / stream).mkdir(parents=True)
        # num_frames null until close: a partial folder renamed by hand still does not open.
        self._write_meta(None)

    def _check_target(self) -> None:
        check_recording_target(self.path, force=self.force)

    def _write_meta(self, num_frames: int | None) -> None:
        text = json.dumps(meta_to_json(self.meta, num_frames=num_frames, encoding=self._encoding), indent=1)
        write_atomic(self._partial / "meta.json", text + "\n")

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
            return meta_error(self.path, f"frame {k}", f"{field}: {reason}")

        fc = frame.camera
        if (fc.width, fc.height) != (cam.width, cam.height):
            raise fail("camera", f"size {fc.width}x{fc.height}, recording is {cam.width}x{cam.height}")
        same = np.allclose(fc.K, cam.K, rtol=0, atol=1e-9) and np.allclose(
            fc.T_cam_base, cam.T_cam_base, rtol=0, atol=1e-9
        )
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
                raise fail(
                    field,
                    "missing but meta says it is recorded"
                    if flag
                    else "given but meta does not record it (set the has_* flag)",
                )
        files = {"rgb": self._rgb(frame.rgb)}
        if meta.has_rel:
            files["depth_rel"] = encode_rel(frame.depth_rel, self._rel_precision)
        if meta.has_gt:
            try:
                files["depth_gt"] = encode_depth_gt(frame.depth_gt_m, self._unit)
            except ValueError as e:
                raise fail("depth_gt_m", str(e)) from None
        if meta.has_seg:
            try:
                files["seg"] = encode_seg(frame.seg)
            except ValueError as e:
                raise fail("seg", str(e)) from None
        for stream, data in files.items():
            (self._partial / stream / frame_name(k, self._streams[stream])).write_bytes(data)
        self._t.append(t)
        self._q.append(q.copy())

    def _rgb(self, rgb: np.ndarray) -> bytes:
        try:
            return encode_rgb(rgb, self._rgb_ext, self._rgb_params)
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
