"""A recording written while it happens: every frame on disk at once, so a crash loses only the frame in flight.

``RecordingWriter`` keeps the joint trajectory in memory and writes ``joints.npz`` at close; a live
session that dies (a kill, a power cut of the process, an exception) would lose it. ``JournaledWriter``
adds one line per frame to ``<path>.partial/journal.jsonl``, *after* that frame's files are written::

    {"k": 12, "t": 0.4, "q": [0.0, -0.785, ...]}

Python's ``repr`` of a float (what ``json`` writes) reads back to the same float64, so the journal
holds t and q bit for bit. The line is flushed to the operating system at once (it survives the
process, not a power cut of the machine: no fsync per frame). ``close`` turns the partial folder into a
recording as ``RecordingWriter`` does and removes the journal; until then ``meta.json`` has
``num_frames: null`` and no reader opens the folder.

``recover_partial`` turns what a crash left (``<path>.partial``) into the recording ``<path>``: a frame
counts when its journal line is complete and every one of its files decodes; any other frame (the one
half-written when the process died, or a damaged one) is dropped alone and the frames after it are kept,
renumbered. The partial folder is only read until the new recording is complete (it is built in
``<path>.recovering`` and renamed), then removed.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from ...core.camera import PinholeCamera
from ...core.types import Frame
from ..outputs import OutputError, output_label, write_atomic
from .codecs import decode_image, decode_rel, frame_name, stream_files
from .meta import PARTIAL_SUFFIX, RecordingError, RecordingMeta, meta_from_json
from .writer import RecordingWriter, check_recording_target

JOURNAL = "journal.jsonl"
"""The per-frame journal inside ``<path>.partial``."""
_RECOVERING = ".recovering"
_FRAME_FILE = re.compile(r"^(\d{6})\.[a-z]+$")

log = logging.getLogger(__name__)


class JournaledWriter(RecordingWriter):
    """A ``RecordingWriter`` whose frames survive a crash (journal in the module docstring).

    Not a context manager for crashes: an exception leaves ``<path>.partial`` for ``recover_partial``
    (call ``abandon``); only ``abort`` discards it. An existing ``<path>.partial`` (a previous session's
    unfinished recording) is refused unless ``force``, which discards it.

    Args:
        path, meta, force: as ``RecordingWriter``; depth_rel is always stored as float32 (lossless).
        rgb_format: "png" (lossless, default) or "jpeg".

    Raises:
        OutputError: ``path`` is refused (``check_recording_target``) or ``<path>.partial`` exists without force.
    """

    def __init__(
        self, path: str | os.PathLike[str], meta: Any, *, force: bool = False, rgb_format: str = "png"
    ) -> None:
        check_live_target(path, force=force)
        super().__init__(path, meta, force=force, rgb_format=rgb_format, rel_precision="float32")
        self._journal = open(self._partial / JOURNAL, "a", encoding="utf-8")  # noqa: SIM115 - open until close

    @property
    def partial_path(self) -> Path:
        """``<path>.partial``, where the frames are while the recording runs."""
        return self._partial

    def append(self, frame: Frame) -> None:
        """Write one frame's files, then its journal line (``RecordingWriter.append`` for the checks)."""
        k = self.num_frames
        super().append(frame)
        line = json.dumps({"k": k, "t": self._t[-1], "q": self._q[-1].tolist()}, allow_nan=False)
        self._journal.write(line + "\n")
        self._journal.flush()

    def close(self) -> None:
        """Finish the recording (``RecordingWriter.close``); files of a frame cut short are removed first."""
        if self._closed:
            return
        self._journal.close()
        try:
            _remove_frames_from(self._partial, self._streams, self.num_frames)
            (self._partial / JOURNAL).unlink()
        except BaseException:
            self.abandon()
            raise
        super().close()

    def abandon(self) -> None:
        """Stop writing and keep ``<path>.partial`` as it is, for ``recover_partial``."""
        if not self._closed:
            self._closed = True
            self._journal.close()

    def abort(self) -> None:
        """Discard everything written (``RecordingWriter.abort``)."""
        self._journal.close()
        super().abort()

    def finish(self, clean: bool) -> None:
        """End of a session: a clean stop completes the recording (``close``), anything else keeps
        ``<path>.partial`` for ``recover_partial`` (``abandon``; nothing kept when no frame was written)."""
        if clean:
            self.close()
            log.info("recorded %d frames to %s", self.num_frames, self.path)
        elif self.num_frames == 0:
            self.abort()
        else:
            self.abandon()
            log.error(
                "recording stopped by an error: %d frames kept in %s (recover: kinedepth-viz serve --data %s --recover)",
                self.num_frames,
                self._partial,
                self._partial,
            )


def check_live_target(
    path: str | os.PathLike[str], *, flag: str | None = None, inputs: dict[str, Any] | None = None, force: bool = False
) -> Path:
    """``check_recording_target`` for a live recording, and no unfinished ``<path>.partial`` beside it
    unless ``force`` (which discards it): a crashed session's frames are never deleted unasked.

    Raises:
        OutputError: one line naming ``flag`` (or the path).
    """
    p = check_recording_target(path, flag=flag, inputs=inputs, force=force)
    partial = p.with_name(p.name + PARTIAL_SUFFIX)
    if os.path.lexists(partial) and not force:
        raise OutputError(
            f"{output_label(flag, path)}: an unfinished recording is at {partial} (a session that did not stop "
            f"cleanly): recover it (kinedepth-viz serve --data {partial} --recover) or pass --force to discard it"
        )
    return p


def _remove_frames_from(folder: Path, streams: dict[str, str], first: int) -> None:
    """Delete every stream file of frame ``first`` or later (a frame written only in part)."""
    for stream in streams:
        for name in os.listdir(folder / stream):
            m = _FRAME_FILE.match(name)
            if m and int(m.group(1)) >= first:
                (folder / stream / name).unlink()


@dataclasses.dataclass(frozen=True)
class RecoverReport:
    """What ``recover_partial`` made of a partial recording."""

    path: Path
    """The recording written."""
    num_frames: int
    """Frames kept."""
    dropped: tuple[str, ...]
    """One line per frame dropped (``frame K: reason``), in order."""


def partial_and_target(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(``X.partial``, ``X``) for ``path`` given as either. Raises RecordingError if there is no ``X.partial``."""
    p = Path(path)
    partial = p if p.name.endswith(PARTIAL_SUFFIX) else p.with_name(p.name + PARTIAL_SUFFIX)
    target = partial.with_name(partial.name[: -len(PARTIAL_SUFFIX)])
    if not partial.is_dir():
        raise RecordingError(f"{partial}: no partial recording to recover (not a folder)")
    return partial, target


def _journal_lines(partial: Path) -> list[tuple[int, float, np.ndarray]]:
    """The complete journal lines (k, t, q); a last line cut short by the crash is ignored."""
    try:
        text = (partial / JOURNAL).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RecordingError(f"{partial}: {JOURNAL}: missing (not a live recording, nothing to recover)") from None
    out = []
    for line in text.split("\n")[:-1]:  # the part after the last newline was never completed
        try:
            d = json.loads(line)
            out.append((int(d["k"]), float(d["t"]), np.asarray(d["q"], dtype=np.float64)))
        except (ValueError, KeyError, TypeError):
            continue  # a damaged line: its frame is not known to be complete
    return out


def recover_partial(path: str | os.PathLike[str], *, force: bool = False) -> RecoverReport:
    """Turn the complete frames of a crashed live recording (``X.partial``) into the recording ``X``.

    Args:
        path: ``X.partial`` (or ``X``, with ``X.partial`` beside it).
        force: replace an existing recording at ``X``.

    Raises:
        RecordingError: no partial folder or journal, its meta.json unusable, no complete frame.
        OutputError: ``X`` exists (without force) or is not a recording.
    """
    partial, target = partial_and_target(path)
    check_recording_target(target, force=force)
    try:
        raw = json.loads((partial / "meta.json").read_text(encoding="utf-8"))
        raw["num_frames"] = 0
        meta, enc = meta_from_json(raw)
    except (OSError, ValueError) as e:
        raise RecordingError(f"{partial}: meta.json: {e}") from None
    streams = stream_files(meta.has_rel, meta.has_gt, meta.has_seg, ".png" if enc["rgb"] == "png" else ".jpg")
    cam, J = meta.camera, len(meta.joint_names)
    kept: list[tuple[int, float, np.ndarray]] = []
    dropped: list[str] = []
    seen: set[int] = set()
    for k, t, q in _journal_lines(partial):
        reason = _frame_problem(partial, streams, k, cam.width, cam.height)
        if reason is None and (q.shape != (J,) or not np.all(np.isfinite(q)) or not np.isfinite(t)):
            reason = f"journal: q of shape {q.shape} or t not finite"
        if reason is None and kept and t < kept[-1][1]:
            reason = f"journal: t {t} s before the previous frame's"
        if reason is None and k in seen:
            reason = "journal: frame written twice"
        seen.add(k)
        if reason is None:
            kept.append((k, t, q))
        else:
            dropped.append(f"frame {k}: {reason}")
    journaled = {k for k, _, _ in _journal_lines(partial)}
    stray = sorted({int(m.group(1)) for s in streams for n in os.listdir(partial / s) if (m := _FRAME_FILE.match(n))})
    dropped += [f"frame {k}: no journal line (written only in part)" for k in stray if k not in journaled]
    if not kept:
        raise RecordingError(f"{partial}: no complete frame to recover ({len(dropped)} incomplete)")

    work = target.with_name(target.name + _RECOVERING)
    shutil.rmtree(work, ignore_errors=True)  # left by an interrupted recovery: never a recording
    for s in streams:
        (work / s).mkdir(parents=True)
    for new, (old, _, _) in enumerate(kept):
        for s, ext in streams.items():
            src, dst = partial / s / frame_name(old, ext), work / s / frame_name(new, ext)
            try:
                os.link(src, dst)  # no copy where the file system allows it
            except OSError:
                shutil.copy2(src, dst)
    np.savez_compressed(work / "joints.npz", t=np.array([t for _, t, _ in kept]), q=np.stack([q for _, _, q in kept]))
    raw["num_frames"] = len(kept)
    write_atomic(work / "meta.json", json.dumps(raw, indent=1) + "\n")  # last: marks the folder complete
    check_recording_target(target, force=force)  # the path may have appeared meanwhile
    if target.exists():
        old = target.with_name(f"{target.name}.replaced-{os.getpid()}")
        os.rename(target, old)
        os.rename(work, target)
        shutil.rmtree(old)
    else:
        os.rename(work, target)
    shutil.rmtree(partial)
    return RecoverReport(path=target, num_frames=len(kept), dropped=tuple(dropped))


def _frame_problem(partial: Path, streams: dict[str, str], k: int, width: int, height: int) -> str | None:
    """Why frame ``k`` of the partial folder cannot be kept (a file missing or not decoding), or None."""
    for s, ext in streams.items():
        rel = f"{s}/{frame_name(k, ext)}"
        try:
            data = (partial / rel).read_bytes()
            if s == "depth_rel":
                decode_rel(data, (height, width))
            else:
                decode_image(data, ext, s, (width, height))
        except FileNotFoundError:
            return f"{rel} missing"
        except Exception as e:  # a damaged file: this frame only
            return f"{rel}: {' '.join(str(e).split())}"
    return None


class RecordedSource:
    """A frame source (``read() -> Frame | None``, ``meta``) whose every frame read is also appended to ``writer``.

    The frame is written as read, before anyone uses it: the recording holds exactly what the
    consumer (the live app's estimator) was given, ``depth_rel`` included.
    """

    def __init__(self, source: Any, writer: JournaledWriter) -> None:
        self.source, self.writer = source, writer
        self.meta = source.meta

    def read(self) -> Frame | None:
        frame = self.source.read()
        if frame is not None:
            self.writer.append(frame)
        return frame


def live_writer(
    path: str | os.PathLike[str],
    camera: PinholeCamera,
    fps: float,
    robot_model: Any,
    robot: str,
    keypoints: str | os.PathLike[str] | None,
    *,
    force: bool = False,
    source: str = "",
) -> JournaledWriter:
    """The writer of a live session's recording: its camera, frame rate, robot and keypoint spec.

    Args:
        robot_model: the loaded ``RobotModel`` (q is recorded in its actuated joint order).
        robot: "panda" or the URDF path (stored resolved, so the recording replays from any folder).
        keypoints: the keypoint spec file (None: the Panda's); its text is embedded.
    """
    from ...robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, read_keypoint_spec
    from ...robot.urdf import PANDA

    spec = Path(keypoints or DEFAULT_KEYPOINT_SPEC)
    meta = RecordingMeta(
        camera=camera,
        fps=fps,
        joint_names=tuple(robot_model.actuated_joint_names),
        robot=robot if robot in ("", PANDA) else str(Path(robot).expanduser().resolve()),
        keypoints_toml=read_keypoint_spec(spec, link_names=tuple(robot_model.link_names))[0],
        seg_labels={},
        has_rel=True,
        has_gt=False,
        has_seg=False,
        source=source,
    )
    return JournaledWriter(path, meta, force=force)
