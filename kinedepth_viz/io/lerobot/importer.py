"""LeRobot v3 episode -> recording: one camera's frames, the joint angles of each, a calibration file.

Each data row of the episode (``observation.state`` at ``timestamp``) is paired with the video frame
whose presentation time is nearest to ``videos/<key>/from_timestamp + timestamp``; a row with no frame
within half a frame period is an error naming the video (LeRobot itself decodes by timestamp with a
1e-4 s tolerance: the rows and frames of a dataset are meant to coincide). Frame ``t`` is the row's
timestamp from the episode's first row; q is the state vector mapped to the robot's joints by
``state_joints`` (one URDF joint name per entry, "-" to skip one: a gripper width, say).

The result is an RGB-only recording (``has_rel``, ``has_gt``, ``has_seg`` all False), as
``import-rosbag`` writes: relative depth comes from a depth model when it is served or evaluated
(``--mde-onnx``), there is no ground truth. The camera is the calibration file's (``io.calibration``:
K, width, height, T_cam_base); its size must be the video's.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from ...core.camera import PinholeCamera
from ...core.types import Frame
from ...robot.urdf import PANDA
from ..calibration import CalibrationError, load_calibration
from ..recording.meta import RecordingMeta
from ..recording.writer import RecordingWriter, check_recording_target
from .dataset import LeRobotError, episode_row, episode_states, looks_like_pose, need, read_info, state_names
from .video import frame_times, frames_at

SKIP = "-"
"""The ``state_joints`` entry that skips a state entry."""


@dataclasses.dataclass(frozen=True)
class LeRobotImport:
    """What ``import_lerobot`` did."""

    path: Path
    """The recording written."""
    num_frames: int
    """Frames written (the episode's rows)."""
    video: Path
    """The video file the frames came from."""
    fps: float
    """The dataset's frame rate, Hz (the recording's nominal fps)."""
    camera: PinholeCamera
    """The recording's camera (the calibration file's)."""
    max_time_offset_s: float
    """Largest |frame time - row time| over the episode, s."""


def state_mapping(
    state_joints: Sequence[str],
    robot_joints: Sequence[str],
    defaults: Mapping[str, float],
    *,
    state_key: str,
    names: tuple[str, ...] | None,
    dim: int,
    where: str,
) -> tuple[np.ndarray, np.ndarray]:
    """(index into the state vector per robot joint, -1 = default; the defaults) from ``state_joints``.

    Raises:
        LeRobotError: an end-effector pose state, a count other than the state's, an unknown or
            repeated joint, a robot joint neither mapped nor defaulted.
    """
    shown = f" (names: {', '.join(names)})" if names else ""
    if looks_like_pose(state_key, names):
        raise LeRobotError(
            f"{where}: {state_key}{shown} looks like an end-effector pose, not joint angles: name a feature "
            "holding joint positions with --state-key, and map its entries with --state-joints"
        )
    entries = [n.strip() for item in state_joints for n in item.split(",") if n.strip()]
    if len(entries) != dim:
        raise LeRobotError(
            f"{where}: {state_key} has {dim} entries{shown}, --state-joints gives {len(entries)}: give one URDF "
            f"joint name per entry, '{SKIP}' to skip one (robot joints: {', '.join(robot_joints)})"
        )
    mapped = [n for n in entries if n != SKIP]
    unknown = [n for n in mapped if n not in robot_joints]
    if unknown:
        raise LeRobotError(
            f"--state-joints: {', '.join(map(repr, unknown))} not joint(s) of the robot ({', '.join(robot_joints)})"
        )
    twice = sorted({n for n in mapped if mapped.count(n) > 1} | (set(mapped) & set(defaults)))
    if twice:
        raise LeRobotError(f"--state-joints: {', '.join(map(repr, twice))} given more than once (or also defaulted)")
    missing = [n for n in robot_joints if n not in mapped and n not in defaults]
    if missing:
        raise LeRobotError(
            f"--state-joints: the robot's joint(s) {', '.join(missing)} not mapped: add them, or give a constant "
            "with --joint-default NAME=VALUE"
        )
    idx = np.array([entries.index(n) if n in mapped else -1 for n in robot_joints], dtype=np.intp)
    const = np.array([defaults.get(n, 0.0) for n in robot_joints], dtype=np.float64)
    return idx, const


def import_lerobot(
    dataset: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    episode: int,
    camera_key: str,
    state_joints: Sequence[str],
    calib: str | os.PathLike[str],
    state_key: str = "observation.state",
    joint_defaults: Mapping[str, float] | None = None,
    robot: str = PANDA,
    keypoints: str | os.PathLike[str] | None = None,
    rgb_format: Literal["png", "jpeg"] = "png",
    force: bool = False,
    source: str = "",
) -> LeRobotImport:
    """Convert one episode of a LeRobot v3 dataset into an RGB-only recording at ``out``.

    Args:
        dataset: the dataset folder (``meta/info.json`` inside).
        out: recording folder to create (never inside ``dataset``; checked before anything is read).
        episode: ``episode_index`` to import.
        camera_key: the video feature, e.g. "observation.images.front".
        state_joints: one URDF joint name per entry of ``state_key`` ("-": skip it); items may hold
            several names separated by commas.
        calib: calibration file (``io.calibration.load_calibration``); its width x height must be the video's.
        state_key: the feature holding joint positions (default "observation.state").
        joint_defaults: constant values of robot joints the state lacks (e.g. a finger).
        robot, keypoints: "panda" or a URDF path and its keypoint spec (stored in the recording).
        rgb_format, force, source: as ``RecordingWriter`` / ``meta.source``.

    Raises:
        LeRobotError: anything about the dataset, the episode, the video or the mapping, in one line naming the file.
        OutputError: ``out`` must not be written.
    """
    from ...robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, read_keypoint_spec
    from ...robot.model import RobotModel

    dataset = Path(dataset)
    inputs = {"dataset": dataset, "calib": calib, "keypoints": keypoints, "robot": None if robot == PANDA else robot}
    check_recording_target(out, force=force, inputs=inputs)
    if keypoints is None and robot != PANDA:
        raise LeRobotError("a URDF robot needs its keypoint spec (--keypoints FILE)")
    info = read_info(dataset)
    if camera_key not in info.video_keys:
        raise LeRobotError(
            f"{dataset / 'meta' / 'info.json'}: no video feature {camera_key!r} (videos: {', '.join(info.video_keys) or 'none'})"
        )
    try:
        camera = load_calibration(calib)
    except CalibrationError as e:
        raise LeRobotError(str(e)) from None
    robot = robot if robot == PANDA else str(Path(robot).expanduser().resolve())
    model = RobotModel.from_name(robot)
    names = tuple(model.actuated_joint_names)
    try:
        kp_text = read_keypoint_spec(keypoints or DEFAULT_KEYPOINT_SPEC, link_names=tuple(model.link_names))[0]
    except (OSError, ValueError) as e:
        raise LeRobotError(f"keypoints: {e}") from None

    row = episode_row(info, episode)
    data_file, ts, states = episode_states(info, row, state_key)
    idx, const = state_mapping(
        state_joints,
        names,
        dict(joint_defaults or {}),
        state_key=state_key,
        names=state_names(info, state_key),
        dim=states.shape[1],
        where=str(data_file),
    )
    q = np.where(idx >= 0, states[:, np.maximum(idx, 0)], const[None])

    key = camera_key
    video = info.file(
        info.video_path.format(
            video_key=key,
            chunk_index=int(need(row, f"videos/{key}/chunk_index")),
            file_index=int(need(row, f"videos/{key}/file_index")),
        )
    )
    start, end = float(need(row, f"videos/{key}/from_timestamp")), float(need(row, f"videos/{key}/to_timestamp"))
    tol = 0.5 / info.fps
    pts, tb, (w, h) = frame_times(video, start - tol, end + tol)
    if (w, h) != (camera.width, camera.height):
        raise LeRobotError(
            f"{calib}: calibration is {camera.width}x{camera.height}, the video {video} is {w}x{h}: "
            "calibrate at the video's size"
        )
    match, offset = _match(video, pts, tb, start + ts, tol)

    meta = RecordingMeta(
        camera=camera,
        fps=info.fps,
        joint_names=names,
        robot=robot,
        keypoints_toml=kp_text,
        seg_labels={},
        has_rel=False,
        has_gt=False,
        has_seg=False,
        source=source,
    )
    t_rec = ts - ts[0]
    with RecordingWriter(out, meta, force=force, rgb_format=rgb_format) as writer:
        k = 0
        for p, rgb in frames_at(video, np.unique(match), float(pts.min() * tb) if pts.size else start):
            while k < len(match) and match[k] == p:  # rows in time order; a frame may serve two rows
                writer.append(Frame(index=k, t=float(t_rec[k]), rgb=rgb, q=q[k], camera=camera))
                k += 1
        if k != len(match):
            raise LeRobotError(f"{video}: frames came out of time order ({k} of {len(match)} rows written)")
    return LeRobotImport(
        path=Path(out), num_frames=len(match), video=video, fps=info.fps, camera=camera, max_time_offset_s=offset
    )


def _match(video: Path, pts: np.ndarray, tb: object, want_s: np.ndarray, tol: float) -> tuple[np.ndarray, float]:
    """(pts of the frame nearest each wanted time, the largest offset); a time with none within ``tol`` raises."""
    if pts.size == 0:
        raise LeRobotError(f"{video}: no frame of the episode in the file (a truncated or wrong file?)")
    times = pts.astype(np.float64) * float(tb)
    j = np.clip(np.searchsorted(times, want_s), 1, max(1, times.size - 1))
    lo = np.clip(j - 1, 0, times.size - 1)
    hi = np.clip(j, 0, times.size - 1)
    best = np.where(np.abs(times[lo] - want_s) <= np.abs(times[hi] - want_s), lo, hi)
    off = np.abs(times[best] - want_s)
    bad = np.flatnonzero(off > tol)
    if bad.size:
        r = int(bad[0])
        raise LeRobotError(
            f"{video}: no frame within {tol * 1e3:.1f} ms of {want_s[r]:.4f} s (row {r} of the episode; frames of "
            f"the episode in the file: {times.size}, up to {times[-1]:.4f} s): a truncated file?"
        )
    return pts[best], float(off.max())
