"""Static export: replay a recording into a ``.viser`` file that viser's client plays without Python.

The replay drives the same ``SceneView`` as the live app on a private server (127.0.0.1, free port,
no browser); ``server.get_scene_serializer()`` records every scene message with one frame period of
sleep between frames. GUI panels are not part of a scene recording.

To watch the file, serve viser's bundled client next to it and open it with ``?playbackPath=``::

    kinedepth-viz export --data demo_data/panda_random --out static/demo.viser --client-dir static/
    python -m http.server -d static 8000
    # browser: http://127.0.0.1:8000/?playbackPath=demo.viser
"""

from __future__ import annotations

import logging
from pathlib import Path

import viser

from ..io.outputs import check_outputs, write_atomic
from ..io.recording.meta import FrameError
from .config import DisplayConfig, EstimatorConfig
from .scene_view import SceneView
from .session import ReplaySession
from .views import frustum_thumbnail

log = logging.getLogger(__name__)


def client_build_dir() -> Path:
    """The folder of viser's prebuilt browser client (``index.html``) inside the installed package."""
    return Path(viser.__file__).resolve().parent / "client" / "build"


def embed_html(scene: bytes, *, dark_mode: bool = False) -> str:
    """viser's client with a serialized scene embedded: what ``StateSerializer.as_html`` builds (viser 1.1.1:
    the scene base64 in ``window.__VISER_EMBED_DATA__``, read by the client's App.tsx), from bytes already
    serialized, since a serializer serializes once and the ``.viser`` file needs the same bytes."""
    import base64

    client = (client_build_dir() / "index.html").read_text(encoding="utf-8")
    b64 = base64.b64encode(scene).decode("ascii")
    inject = (
        f'<script>window.__VISER_EMBED_DATA__="{b64}";'
        f"window.__VISER_EMBED_CONFIG__={{darkMode:{'true' if dark_mode else 'false'}}};</script>"
    )
    head_end = client.index("</head>")
    return client[:head_end] + inject + client[head_end:]


def html_path(out: str | Path) -> Path:
    """The self-contained HTML replay written beside the ``.viser`` file ``out`` (same name, ``.html``)."""
    return Path(out).with_suffix(".html")


def export_outputs(
    out: str | Path,
    client_dir: str | Path | None,
    *,
    flags: tuple[str | None, str | None] = (None, None),
    html: bool = False,
) -> list[tuple[str | None, Path]]:
    """What ``export_static`` writes, as ``(flag, path)`` for ``io.outputs.check_outputs``: the ``.viser``
    file, with ``html`` the HTML beside it, with ``client_dir`` its ``index.html``; ``flags`` name ``out`` and
    ``client_dir`` in messages."""
    files = [(flags[0], Path(out))] + ([("--html", html_path(out))] if html else [])
    return files + ([] if client_dir is None else [(flags[1], Path(client_dir) / "index.html")])


def export_static(
    data: str | Path,
    out: str | Path,
    *,
    method: str = "kf",
    max_points: int = 20_000,
    max_frames: int | None = None,
    robot_meshes: str = "collision",
    client_dir: str | Path | None = None,
    force: bool = False,
    html: bool = False,
) -> Path:
    """Write a ``.viser`` scene recording of a replay of ``data``.

    Args:
        data: the recording folder.
        out: the ``.viser`` file to write (parent folders are created).
        method: estimator name.
        max_points: points per frame of the metric cloud (file size grows with it: 15 bytes/point/frame).
        max_frames: export only the first frames (None: all).
        robot_meshes: robot meshes, "collision" (small file) or "visual" (~10 MB more).
        client_dir: if given, also copy viser's client (``index.html``) there to play the file offline.
        html: also write a self-contained HTML replay beside ``out`` (``html_path``: viser's ``as_html``, the
            client and the scene in one file, opened straight from disk, no server).
        force: replace existing files. Either way the outputs are checked before the replay
            (``io.outputs.check_outputs``: never inside the recording, a writable folder) and written atomically.

    Returns:
        The path written.

    Raises:
        OutputError: an output that must not be written. SessionError: the recording cannot be replayed.
    """
    check_outputs(export_outputs(out, client_dir, html=html), inputs={"recording": data}, force=force)
    session = ReplaySession.open(data, config=EstimatorConfig(method=method))
    out = Path(out)
    display = DisplayConfig(max_points=max_points).clamped(has_gt=session.has_gt)
    n = len(session) if max_frames is None else max(1, min(len(session), int(max_frames)))
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = SceneView(server, session, robot_meshes=robot_meshes)
        serializer = server.get_scene_serializer()
        period = 1.0 / session.fps
        for i in range(n):
            try:
                res = session.result(i, display)
            except FrameError:
                continue  # an unreadable frame: logged once by the session
            except Exception:
                log.exception("frame %d failed; skipped in the export", i)
                continue
            view.update(res, display, frustum_image=frustum_thumbnail(res.rgb) if display.show_frustum else None)
            serializer.insert_sleep(period)
        scene = serializer.serialize()  # viser allows one call per serializer
        write_atomic(out, scene)
        if html:
            write_atomic(html_path(out), embed_html(scene))
    finally:
        server.stop()
        session.close()
    if client_dir is not None:
        write_atomic(Path(client_dir) / "index.html", (client_build_dir() / "index.html").read_bytes())
    return out
