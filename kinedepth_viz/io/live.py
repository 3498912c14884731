"""Real inputs: a live camera (or a video) with joint angles from the user's driver, and model depth.

Two FrameSources (docs/architecture.md) that give a Frame its ``depth_rel`` from a
``RelativeDepthModel`` (``io.mde.onnx.OnnxDepthModel``):

- ``RelativeDepthSource`` wraps a recording (random access, ``len``/``[i]``/``meta``) and fills in
  the model's relative depth from the cache beside it (``io.mde.cache.DepthCache``); the recording is never
  written. ``evaluate_recording`` and ``ReplaySession`` take it through their ``source=`` argument.
- ``LiveSource`` reads an OpenCV ``VideoCapture`` (device index, video file or stream URL) and asks
  a joint hook for q at each grab. It is an iterator (no length, no seek).

The joint hook is the one place a robot driver plugs in. ``joint_reader`` is one of:

1. a callable ``() -> q``: called right after ``VideoCapture.grab()``, before the image is decoded,
   so q is read as close to the exposure as this process can;
2. a ``JointReader`` (``read() -> (t, q)``): the same, with the driver's timestamp of q, kept in
   ``LiveSource.last_joint_t`` (clocks of camera and driver are not assumed to agree);
3. a ``TimedJointReader`` (``at(t) -> q``), such as ``JointTrajectory`` loaded from a CSV/NPZ file:
   q interpolated at the frame's time; this stands in for a driver when replaying a video.

A frame whose q is not finite (driver dropout, a time outside the joint file) is skipped with a
warning; it never reaches an estimator.
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from ..core.camera import PinholeCamera
from ..core.types import Frame
from .mde.base import RelativeDepthModel
from .mde.cache import DepthCache, default_cache_dir
from .recording.meta import FALLBACK_FPS

log = logging.getLogger(__name__)

__all__ = [
    "JointReader",
    "JointTrajectory",
    "LiveMeta",
    "LiveSource",
    "LiveSourceError",
    "RelativeDepthSource",
    "TimedJointReader",
]


class LiveSourceError(RuntimeError):
    """A capture, calibration or joint file that cannot be used (one-line message)."""


@runtime_checkable
class JointReader(Protocol):
    """A robot driver's hook: the latest joint sample."""

    def read(self) -> tuple[float, np.ndarray]:
        """(t, q): the sample's timestamp (s, driver clock) and (J,) joint angles in actuated order."""
        ...


@runtime_checkable
class TimedJointReader(Protocol):
    """Joint angles at a given time of the source's clock (e.g. a logged trajectory)."""

    def at(self, t: float) -> np.ndarray:
        """(J,) joint angles at time ``t`` (s from the source's start); NaN where unknown."""
        ...


# ----------------------------------------------------------------------------- recordings + model
class RelativeDepthSource:
    """A recording whose frames get the model's relative depth (cached beside it; never written).

    Args:
        recording: a FrameSource with random access (``recording.Recording``).
        model: the relative depth model.
        cache: where maps are kept; default ``DepthCache(default_cache_dir(recording.path), model)``
            (``<recording>.mde-cache/<model key>/``).
        override: True (default): the model's depth replaces any stored ``depth_rel``; False: only
            frames without one are filled.
    """

    def __init__(
        self, recording: Any, model: RelativeDepthModel, *, cache: DepthCache | None = None, override: bool = True
    ) -> None:
        self.recording = recording
        self.model = model
        self.path = getattr(recording, "path", None)
        if cache is None:
            if self.path is None:
                raise ValueError("recording has no .path: pass cache=DepthCache(folder, model)")
            cache = DepthCache(default_cache_dir(self.path), model)
        self.cache = cache
        self.override = override
        self.meta = dataclasses.replace(recording.meta, has_rel=True)

    def __len__(self) -> int:
        return len(self.recording)

    @property
    def camera(self) -> PinholeCamera:
        return self.meta.camera

    def use_joint_order(self, names: tuple[str, ...]) -> None:
        """The recording's ``use_joint_order`` (q by name in a robot's actuated order)."""
        self.recording.use_joint_order(names)
        self.meta = dataclasses.replace(self.meta, joint_names=tuple(names))

    def __getitem__(self, i: int) -> Frame:
        frame = self.recording[i]
        if frame.depth_rel is not None and not self.override:
            return frame
        return dataclasses.replace(frame, depth_rel=self.cache.get(frame.index, frame.rgb))

    def __str__(self) -> str:
        return str(self.path)


# ----------------------------------------------------------------------------- calibration, joints
class JointTrajectory:
    """Logged joint angles (t, q), interpolated linearly per joint: a driver stand-in for videos.

    Files: ``.npz`` with ``t`` (T,) and ``q`` (T, J) (a recording's ``joints.npz`` works), or
    ``.csv`` with a header row ``t,<joint 1>,...,<joint J>`` (seconds from the video's start,
    radians). ``at(t)`` is NaN outside [t_0, t_end]: such frames are skipped, never extrapolated.
    """

    def __init__(self, t: np.ndarray, q: np.ndarray, joint_names: tuple[str, ...] | None = None) -> None:
        t = np.asarray(t, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0] or t.size == 0:
            raise LiveSourceError(f"joints: expected t (T,) and q (T, J) with T > 0, got {t.shape}, {q.shape}")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise LiveSourceError("joints: t must be finite and strictly increasing")
        self.t, self.q, self.joint_names = t, q, joint_names

    @staticmethod
    def load(path: str | Path) -> JointTrajectory:
        """Read a ``.csv`` or ``.npz`` joint file (formats in the class docstring)."""
        path = Path(path)
        if not path.is_file():
            raise LiveSourceError(f"{path}: joint file not found")
        if path.suffix.lower() == ".npz":
            try:
                with np.load(path, allow_pickle=False) as z:
                    return JointTrajectory(z["t"], z["q"])
            except KeyError as e:
                raise LiveSourceError(f"{path}: no array {e} (expected t and q)") from None
        with open(path, newline="", encoding="utf-8") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
        if len(rows) < 2 or rows[0][0].strip().lower() not in ("t", "time", "t_s"):
            raise LiveSourceError(f"{path}: expected a header row 't,<joint names...>' and at least one sample")
        names = tuple(c.strip() for c in rows[0][1:])
        try:
            data = np.array([[float(c) for c in r] for r in rows[1:]], dtype=np.float64)
        except ValueError as e:
            raise LiveSourceError(f"{path}: {e}") from None
        if data.ndim != 2 or data.shape[1] != len(names) + 1:
            raise LiveSourceError(f"{path}: every row needs t and {len(names)} joint values")
        return JointTrajectory(data[:, 0], data[:, 1:], names)

    def at(self, t: float) -> np.ndarray:
        if not self.t[0] <= t <= self.t[-1]:
            return np.full(self.q.shape[1], np.nan)
        return np.array([np.interp(t, self.t, self.q[:, j]) for j in range(self.q.shape[1])])


# ----------------------------------------------------------------------------- live camera
@dataclasses.dataclass(frozen=True)
class LiveMeta:
    """What a live source knows up front (the subset of ``RecordingMeta`` the app reads)."""

    camera: PinholeCamera
    """The calibrated camera; every frame has its size."""
    fps: float
    """Nominal frame rate, Hz (the capture's, else 30)."""
    joint_names: tuple[str, ...] = ()
    """Actuated joint order of q, if known (empty: not checked)."""
    has_rel: bool = True
    has_gt: bool = False
    has_seg: bool = False


class LiveSource:
    """Frames from an OpenCV capture, q from a joint hook, ``depth_rel`` from a model.

    Args:
        capture: device index (``0``), video file path, or stream URL (anything ``cv2.VideoCapture``
            opens, e.g. ``rtsp://...``, a GStreamer pipeline).
        camera: the calibration (``load_calibration``); its size is the frame size.
        joint_reader: the driver hook (module docstring: callable, ``JointReader`` or
            ``TimedJointReader``).
        model: relative depth model run on every frame.
        fps: at most this many frames per second (sleeps between grabs); None: as fast as they come.
        resize: a capture whose size differs from the calibration's but has the same aspect ratio
            (within 1 %) is resized to it (area interpolation) instead of raising. Only valid when
            the calibration was made in that same sensor mode, scaled.
        joint_names: the expected joint order; q of another length raises.

    Frame times: a video file's frame k is at k / (its fps); a device or stream frame at the
    monotonic clock of its grab, from the first grab. ``index`` counts the frames yielded.

    Raises:
        LiveSourceError: the capture does not open; a frame size differs from the calibration (and
            cannot be resized); q has the wrong length.
    """

    def __init__(
        self,
        capture: int | str,
        camera: PinholeCamera,
        joint_reader: Callable[[], np.ndarray] | JointReader | TimedJointReader,
        *,
        model: RelativeDepthModel,
        fps: float | None = None,
        resize: bool = False,
        joint_names: tuple[str, ...] = (),
    ) -> None:
        if not (isinstance(joint_reader, (JointReader, TimedJointReader)) or callable(joint_reader)):
            raise TypeError("joint_reader must be a callable () -> q, or have read() -> (t, q) or at(t) -> q")
        if fps is not None and not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be finite and > 0, got {fps}")
        self.camera, self.model, self.resize = camera, model, resize
        self._reader = joint_reader
        is_file = isinstance(capture, (str, Path)) and Path(capture).is_file()
        if isinstance(capture, str) and capture.isdigit():
            capture = int(capture)
        self.kind = "device" if isinstance(capture, int) else "file" if is_file else "stream"
        self._cap = cv2.VideoCapture(capture if isinstance(capture, int) else str(capture))
        if self.kind == "device":
            # A driver-side queue would pair an old image with the current q (read after grab):
            # keep one buffered frame (ignored by backends that cannot).
            self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        if not self._cap.isOpened():
            self._cap.release()
            what = {"device": "camera device", "file": "video file", "stream": "stream"}[self.kind]
            hint = "" if self.kind != "stream" or "://" in str(capture) else " (no such file either)"
            raise LiveSourceError(f"cannot open {what} {capture!r}{hint}")
        cap_fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self._file_fps = cap_fps if math.isfinite(cap_fps) and cap_fps > 0 else FALLBACK_FPS
        self._period = None if fps is None else 1.0 / fps
        self.meta = LiveMeta(camera=camera, fps=float(fps or self._file_fps), joint_names=tuple(joint_names))
        self.frames_grabbed = 0
        self.frames_skipped = 0
        self.last_joint_t: float | None = None
        self._index = 0
        self._t0: float | None = None
        self._next_grab = 0.0

    # --------------------------------------------------------------- one frame
    def _joints(self, t: float) -> np.ndarray:
        r = self._reader
        if isinstance(r, TimedJointReader):
            q = r.at(t)
        elif isinstance(r, JointReader):
            self.last_joint_t, q = r.read()
        else:
            q = r()
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        names = self.meta.joint_names
        if names and q.shape != (len(names),):
            raise LiveSourceError(f"joint reader returned {q.size} values for {len(names)} joints")
        return q

    def _image(self, bgr: np.ndarray) -> np.ndarray:
        cam = self.camera
        h, w = bgr.shape[:2]
        if (w, h) != (cam.width, cam.height):
            same_aspect = abs(w * cam.height - h * cam.width) <= 0.01 * w * cam.height
            if not (self.resize and same_aspect):
                how = "pass resize=True (--resize) to scale it" if same_aspect else "recalibrate at the capture's size"
                raise LiveSourceError(
                    f"capture delivers {w}x{h} frames, calibration is {cam.width}x{cam.height}: {how}"
                )
            bgr = cv2.resize(bgr, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
        if bgr.ndim == 2:
            return cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def read(self) -> Frame | None:
        """The next usable frame (grabbed, q read, depth predicted); None at the end of the stream."""
        while True:
            if self._period is not None:
                delay = self._next_grab - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            if not self._cap.grab():
                return None
            now = time.monotonic()
            self._next_grab = now + (self._period or 0.0)
            if self._t0 is None:
                self._t0 = now
            k = self.frames_grabbed
            self.frames_grabbed += 1
            t = k / self._file_fps if self.kind == "file" else now - self._t0
            q = self._joints(t)  # right after grab: closest to the exposure
            ok, bgr = self._cap.retrieve()
            if not ok or bgr is None:
                return None
            if not np.all(np.isfinite(q)):
                self.frames_skipped += 1
                log.warning(
                    "frame grabbed at t=%.3f s: joint angles not finite (%s); skipped",
                    t,
                    np.array2string(q, precision=3),
                )
                continue
            rgb = self._image(bgr)
            depth_rel = np.asarray(self.model.predict(rgb), dtype=np.float32)
            frame = Frame(index=self._index, t=float(t), rgb=rgb, q=q, camera=self.camera, depth_rel=depth_rel)
            self._index += 1
            return frame

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame

    def close(self) -> None:
        """Release the capture."""
        self._cap.release()

    def __enter__(self) -> LiveSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
