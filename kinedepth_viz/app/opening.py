"""Opening a recording for the app (``ReplaySession.open``): validate it, load the robot and keypoints, fail in one line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..core.errors import one_line, with_prefix
from .config import EstimatorConfig


def open_session(
    path: str | Path,
    *,
    config: EstimatorConfig | None = None,
    mesh_kind: str = "visual",
    source: Any | None = None,
    support_plane: Any | None = None,
    frame_cache_mb: float | None = None,
) -> Any:  # -> session.ReplaySession
    """Open and validate a recording and everything needed to replay it.

    Args:
        path: the recording folder.
        config: estimator settings (default: the paper's).
        mesh_kind: robot geometry of the keypoint ray casts ("visual", the default, is what a camera
            sees; "collision" is ~50x fewer triangles; the browser always shows the visual meshes).
        source: frames to replay instead of ``Recording.open(path)`` (``len``/``[i]``/``meta``), e.g.
            ``live.RelativeDepthSource`` adding model relative depth; ``path`` then only names it.
        support_plane: the ``observe.sources.SupportPlane`` offered as keypoints+plane (None: not offered;
            the CLI passes a simulator recording's table, ``sim.scenario.recording_support_plane``).
        frame_cache_mb: memory for decoded frames (``reader.FrameReader``; None: its default, 0: none).

    Raises:
        session.SessionError: missing/invalid recording, robot or keypoint spec; the message is one line.
    """
    from ..io.recording.reader import Recording, align_joint_order
    from ..observe.keypoints import KeypointProjector
    from ..robot.model import robot_with_keypoints
    from .reader import DEFAULT_CACHE_MB, FrameReader
    from .session import ReplaySession, SessionError  # a cycle at import time otherwise (session.open is this)

    path = Path(path)
    if source is None and not path.exists():
        raise SessionError(f"{path}: no such recording")
    try:
        rec = Recording.open(path) if source is None else source
    except Exception as e:  # RecordingError or any read failure: one line for the user
        raise SessionError(one_line(e)) from None
    meta = rec.meta
    if len(rec) == 0:
        raise SessionError(f"{path}: recording has no frames")
    if not meta.has_rel:
        raise SessionError(f"{path}: recording has no relative depth (depth_rel); the app needs it")
    try:
        robot, spec = robot_with_keypoints(meta.robot, meta.keypoints_toml, mesh_kind=mesh_kind, recording=str(path))
        projector = KeypointProjector(robot, spec)
    except Exception as e:
        raise SessionError(with_prefix(path, e)) from None
    try:
        align_joint_order(rec, robot.actuated_joint_names, str(path))
    except Exception as e:
        raise SessionError(one_line(e)) from None
    try:
        reader = FrameReader(rec, cache_mb=DEFAULT_CACHE_MB if frame_cache_mb is None else frame_cache_mb)
        return ReplaySession(rec, robot, spec, projector, config or EstimatorConfig(), support_plane, reader=reader)
    except Exception as e:
        raise SessionError(with_prefix(path, e)) from None
