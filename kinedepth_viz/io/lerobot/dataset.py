"""A LeRobot v3 dataset on disk, read with pyarrow: ``meta/info.json``, the episode table, one episode's rows.

The layout (LeRobot ``CODEBASE_VERSION`` "v3.0"; several episodes share each file)::

    meta/info.json                          codebase_version, fps, features, data_path, video_path
    meta/episodes/chunk-000/file-000.parquet one row per episode: episode_index, length,
                                            data/chunk_index, data/file_index, dataset_from_index,
                                            dataset_to_index, videos/<key>/chunk_index, videos/<key>/file_index,
                                            videos/<key>/from_timestamp, videos/<key>/to_timestamp, tasks, ...
    data/chunk-000/file-000.parquet         one row per frame: observation.state, action, timestamp (s from the
                                            episode's start), frame_index, episode_index, index, task_index
    videos/<key>/chunk-000/file-000.mp4     the frames of one camera, episodes one after another: episode e's
                                            frame at ``timestamp`` is at ``from_timestamp + timestamp`` in the file

The ``lerobot`` package is not needed (it requires Python >= 3.12); pyarrow is the ``[lerobot]`` extra.
Every error is a one-line ``LeRobotError`` naming the file it is about.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

EXTRA_HINT = "needs the 'lerobot' extra: pip install 'kinedepth-viz[lerobot]'"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_GLOB = "meta/episodes/chunk-*/file-*.parquet"

# Names of a pose's components: a state made of these is an end-effector pose, not joint angles.
_POSE_WORDS = frozenset(
    "x y z roll pitch yaw qx qy qz qw rx ry rz pos_x pos_y pos_z quat_x quat_y quat_z quat_w".split()
)
_POSE_PREFIX = re.compile(r"^(ee|eef|tcp|end_effector|cartesian|gripper_pose|pose)[._]?")
_POSE_KEY = re.compile(r"(end_effector|eef|ee_pose|cartesian|tcp|ee_pos)")


class LeRobotError(ValueError):
    """A LeRobot dataset (or an argument about it) that cannot be imported; one line naming the file."""


def pyarrow_parquet() -> Any:
    """``pyarrow.parquet``, or a LeRobotError naming the extra."""
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise LeRobotError(f"reading LeRobot datasets {EXTRA_HINT}") from None
    return pq


@dataclasses.dataclass(frozen=True)
class DatasetInfo:
    """What ``meta/info.json`` says (the fields the import uses)."""

    root: Path
    """The dataset folder."""
    version: str
    """``codebase_version``, e.g. "v3.0"."""
    fps: float
    """Frames per second of the data and the videos."""
    features: dict[str, Any]
    """Feature name -> {dtype, shape, names, info}."""
    data_path: str
    """Format string of the data files (``chunk_index``, ``file_index``)."""
    video_path: str
    """Format string of the video files (``video_key``, ``chunk_index``, ``file_index``)."""

    @property
    def video_keys(self) -> tuple[str, ...]:
        return tuple(k for k, f in self.features.items() if isinstance(f, dict) and f.get("dtype") == "video")

    def file(self, rel: str) -> Path:
        return self.root / rel


def read_info(root: str | Path) -> DatasetInfo:
    """Read and check ``meta/info.json`` (a v3.x dataset with a positive fps)."""
    root = Path(root)
    path = root / "meta" / "info.json"
    if not root.is_dir():
        raise LeRobotError(f"{root}: not a folder (a LeRobot dataset is a folder with meta/info.json)")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise LeRobotError(f"{path}: missing (not a LeRobot dataset)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LeRobotError(f"{path}: unreadable ({' '.join(str(e).split())})") from None
    if not isinstance(d, dict):
        raise LeRobotError(f"{path}: expected a JSON object")
    version = str(d.get("codebase_version", ""))
    if not re.fullmatch(r"v3\.\d+", version):
        raise LeRobotError(
            f"{path}: codebase_version {version or 'missing'!s}: only LeRobot v3 datasets are read "
            "(convert older ones with lerobot's convert_dataset_v21_to_v30)"
        )
    fps = d.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not 0 < fps < 1e4:
        raise LeRobotError(f"{path}: fps: expected a positive number, got {fps!r}")
    features = d.get("features")
    if not isinstance(features, dict):
        raise LeRobotError(f"{path}: features: expected an object")
    return DatasetInfo(
        root=root,
        version=version,
        fps=float(fps),
        features=features,
        data_path=str(d.get("data_path") or DATA_PATH),
        video_path=str(d.get("video_path") or VIDEO_PATH),
    )


def episode_row(info: DatasetInfo, episode: int) -> dict[str, Any]:
    """The row of ``meta/episodes`` for ``episode`` (all its columns, as Python values)."""
    pq = pyarrow_parquet()
    files = sorted(info.root.glob(EPISODES_GLOB))
    if not files:
        raise LeRobotError(f"{info.root / 'meta' / 'episodes'}: no chunk-*/file-*.parquet (not a v3 dataset?)")
    known: list[int] = []
    for f in files:
        try:
            table = pq.read_table(f)
        except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ... on a damaged file
            raise LeRobotError(f"{f}: unreadable parquet ({' '.join(str(e).split())})") from None
        if "episode_index" not in table.column_names:
            raise LeRobotError(f"{f}: no episode_index column")
        idx = table.column("episode_index").to_pylist()
        if episode in idx:
            row = {name: table.column(name)[idx.index(episode)].as_py() for name in table.column_names}
            row["_file"] = f
            return row
        known += idx
    span = f"{min(known)}..{max(known)}" if known else "none"
    raise LeRobotError(f"{info.root / 'meta' / 'episodes'}: episode {episode} not in the dataset (episodes {span})")


def need(row: dict[str, Any], key: str) -> Any:
    """``row[key]`` of an episode row, or a LeRobotError naming the episodes file and the column."""
    if row.get(key) is None:
        raise LeRobotError(f"{row['_file']}: episode {row.get('episode_index')}: column {key!r} missing")
    return row[key]


def episode_states(info: DatasetInfo, row: dict[str, Any], state_key: str) -> tuple[Path, np.ndarray, np.ndarray]:
    """(data file, timestamps (T,) float64 s from the episode's start, states (T, D) float64) of one
    episode, sorted by frame_index."""
    pq = pyarrow_parquet()
    rel = info.data_path.format(
        chunk_index=int(need(row, "data/chunk_index")), file_index=int(need(row, "data/file_index"))
    )
    path = info.file(rel)
    ep = int(row["episode_index"])
    if not path.is_file():
        raise LeRobotError(f"{path}: missing (named by episode {ep} in {row['_file']})")
    try:
        table = pq.read_table(path, filters=[("episode_index", "=", ep)])
    except Exception as e:
        raise LeRobotError(f"{path}: unreadable parquet ({' '.join(str(e).split())})") from None
    for col in (state_key, "timestamp", "frame_index"):
        if col not in table.column_names:
            cols = ", ".join(c for c in table.column_names if c.startswith("observation"))
            raise LeRobotError(f"{path}: no column {col!r} (observation columns: {cols or 'none'})")
    if table.num_rows == 0:
        raise LeRobotError(f"{path}: no rows of episode {ep}")
    order = np.argsort(np.asarray(table.column("frame_index").to_pylist()), kind="stable")
    t = np.asarray(table.column("timestamp").to_pylist(), dtype=np.float64)[order]
    try:
        states = np.asarray(table.column(state_key).to_pylist(), dtype=np.float64)[order]
    except (TypeError, ValueError):
        raise LeRobotError(f"{path}: {state_key}: not a fixed-length numeric vector per row") from None
    if states.ndim == 1:
        states = states[:, None]
    if states.ndim != 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise LeRobotError(f"{path}: {state_key} / timestamp: expected (T, D) states and increasing times")
    return path, t, states


def state_names(info: DatasetInfo, state_key: str) -> tuple[str, ...] | None:
    """The names ``info.json`` gives the state vector's entries (a list, or lists in a dict), if any."""
    feat = info.features.get(state_key)
    if not isinstance(feat, dict):
        return None
    names = feat.get("names")
    if isinstance(names, dict):
        names = [n for v in names.values() if isinstance(v, list) for n in v]
    shape = feat.get("shape") or [None]
    if isinstance(names, list) and all(isinstance(n, str) for n in names) and len(names) == shape[0]:
        return tuple(names)
    return None


def looks_like_pose(state_key: str, names: tuple[str, ...] | None) -> bool:
    """Whether a state is an end-effector pose: its key says so, or 3+ of its names are pose components."""
    if _POSE_KEY.search(state_key.lower()):
        return True
    if not names:
        return False
    words = [_POSE_PREFIX.sub("", n.strip().lower()) for n in names]
    return sum(w in _POSE_WORDS for w in words) >= 3
