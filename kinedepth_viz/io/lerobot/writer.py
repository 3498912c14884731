"""Write a small LeRobot v3 dataset: every episode in one data file and, per camera, one mp4.

The layout is the one ``dataset`` reads (and LeRobot's ``LeRobotDatasetMetadata`` writes):
``meta/info.json`` (``codebase_version`` "v3.0"), ``meta/episodes/chunk-000/file-000.parquet``,
``meta/tasks.parquet``, ``data/chunk-000/file-000.parquet`` and ``videos/<key>/chunk-000/file-000.mp4``,
the episodes one after another in each file (episode e's video span from ``from_timestamp`` to
``to_timestamp``). No ``meta/stats.json`` is written (LeRobot's training statistics; nothing here
reads it). Used by the tests and to hand simulator episodes to LeRobot tools.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import check_output
from .dataset import DATA_PATH, VIDEO_PATH, pyarrow_parquet
from .video import encode_video

_CODEC_NAMES = {"libx264": "h264", "h264": "h264", "libsvtav1": "av1", "mpeg4": "mpeg4"}


@dataclasses.dataclass(frozen=True)
class LeRobotEpisode:
    """One episode to write."""

    images: dict[str, np.ndarray]
    """Camera key -> (T, H, W, 3) uint8 RGB frames."""
    state: np.ndarray
    """(T, D) joint positions (``observation.state``), stored as float32."""
    task: str = "move"
    """The task's text."""


def write_lerobot_dataset(
    root: str | os.PathLike[str],
    episodes: Sequence[LeRobotEpisode],
    *,
    fps: float,
    state_names: Sequence[str] | None = None,
    state_key: str = "observation.state",
    codec: str = "libx264",
    robot_type: str | None = None,
    force: bool = False,
) -> Path:
    """Write ``episodes`` as a LeRobot v3 dataset at ``root`` (built beside it, renamed when complete).

    Args:
        root: the dataset folder to create (an existing one only with ``force``).
        episodes: at least one; every episode has the same cameras, image size and state length.
        fps: frames per second; frame i of an episode has ``timestamp`` i / fps.
        state_names: the names of the state entries (``info.json`` features), or None.
        codec: the video encoder ("libx264" H.264, "libsvtav1" AV1, "mpeg4").

    Returns:
        ``root``.
    """
    pq = pyarrow_parquet()
    root = check_output(root, force=force, kind="tree")
    if not episodes:
        raise ValueError("no episodes to write")
    work = root.with_name(f".{root.name}.writing-{os.getpid()}")
    shutil.rmtree(work, ignore_errors=True)
    try:
        _write(work, episodes, fps, state_names, state_key, codec, robot_type, pq)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    if root.exists():
        shutil.rmtree(root)
    os.rename(work, root)
    return root


def _write(
    work: Path,
    episodes: Sequence[LeRobotEpisode],
    fps: float,
    state_names: Sequence[str] | None,
    state_key: str,
    codec: str,
    robot_type: str | None,
    pq: Any,
) -> None:
    """The dataset's files under ``work`` (``write_lerobot_dataset``'s arguments)."""
    import pyarrow as pa

    keys = sorted(episodes[0].images)
    dim = int(np.asarray(episodes[0].state).shape[1])
    tasks = sorted({e.task for e in episodes})
    rows: dict[str, list] = {
        k: [] for k in (state_key, "timestamp", "frame_index", "episode_index", "index", "task_index")
    }
    ep_rows: dict[str, list] = {}
    total = 0
    for e, ep in enumerate(episodes):
        n = len(ep.state)
        if sorted(ep.images) != keys or np.asarray(ep.state).shape != (n, dim):
            raise ValueError(f"episode {e}: cameras or state shape differ from episode 0's")
        rows[state_key] += np.asarray(ep.state, dtype=np.float32).tolist()
        rows["timestamp"] += [np.float32(i / fps) for i in range(n)]
        rows["frame_index"] += list(range(n))
        rows["episode_index"] += [e] * n
        rows["index"] += list(range(total, total + n))
        rows["task_index"] += [tasks.index(ep.task)] * n
        start = total / fps
        entry = {
            "episode_index": e,
            "tasks": [ep.task],
            "length": n,
            "data/chunk_index": 0,
            "data/file_index": 0,
            "dataset_from_index": total,
            "dataset_to_index": total + n,
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
        }
        for key in keys:
            entry |= {
                f"videos/{key}/chunk_index": 0,
                f"videos/{key}/file_index": 0,
                f"videos/{key}/from_timestamp": start,
                f"videos/{key}/to_timestamp": start + n / fps,
            }
        for k, v in entry.items():
            ep_rows.setdefault(k, []).append(v)
        total += n

    features: dict[str, dict] = {}
    for key in keys:
        h, w = episodes[0].images[key].shape[1:3]
        path = work / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True)
        used = encode_video(path, (img for ep in episodes for img in ep.images[key]), fps=fps, codec=codec)
        features[key] = {
            "dtype": "video",
            "shape": [int(h), int(w), 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": int(h),
                "video.width": int(w),
                "video.codec": _CODEC_NAMES.get(used, used),
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        }
    features[state_key] = {"dtype": "float32", "shape": [dim], "names": list(state_names) if state_names else None}
    for name, dtype in (
        ("timestamp", "float32"),
        *((c, "int64") for c in ("frame_index", "episode_index", "index", "task_index")),
    ):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}

    data = work / DATA_PATH.format(chunk_index=0, file_index=0)
    data.parent.mkdir(parents=True)
    columns = {k: v for k, v in rows.items() if k != state_key}
    table = pa.table(
        {
            state_key: pa.array(rows[state_key], type=pa.list_(pa.float32(), dim)),
            **{k: pa.array(v, type=pa.float32() if k == "timestamp" else pa.int64()) for k, v in columns.items()},
        }
    )
    pq.write_table(table, data)
    meta_ep = work / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    meta_ep.parent.mkdir(parents=True)
    pq.write_table(pa.table(ep_rows), meta_ep)
    pq.write_table(pa.table({"task_index": list(range(len(tasks))), "task": tasks}), work / "meta" / "tasks.parquet")
    info = {
        "codebase_version": "v3.0",
        "robot_type": robot_type,
        "total_episodes": len(episodes),
        "total_frames": total,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
    }
    (work / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n", encoding="utf-8")
