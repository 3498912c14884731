"""``serve``: open a recording (failing in one line before any server) and run the app on it until Ctrl-C."""

from __future__ import annotations

from pathlib import Path

from .config import EstimatorConfig


def serve(
    data: str | Path,
    *,
    method: str = "kf",
    host: str = "127.0.0.1",
    port: int = 8080,
    source: object | None = None,
    support_plane: object | None = None,
    config: EstimatorConfig | None = None,
    settings: str | Path | None = None,
    frame_cache_mb: float | None = None,
) -> None:
    """Open ``data`` (fails before any server starts) and serve the app until Ctrl-C.

    ``config``: the estimator's starting setting (``serve --config``; its method replaces ``method``).

    ``source``: frames to replay instead of the recording at ``data`` (see ``ReplaySession.open``).
    ``support_plane``: the ``observe.sources.SupportPlane`` offered as keypoints+plane (None: not offered).
    ``settings``: a settings file (``app.settings``) to start from if it exists (its method wins over
    ``method``), and that "Save settings" writes.
    ``frame_cache_mb``: the decoded-frame budget (``app.reader.FrameReader``; None: its default).
    """
    from ..io.outputs import check_output
    from ..presets import check_method
    from .config import METHODS, fit_regressor
    from .server import App
    from .session import ReplaySession, SessionError
    from .settings import load

    config = fit_regressor(EstimatorConfig(method=method) if config is None else config)
    check_method(config.method, METHODS, error=SessionError)
    display = None
    if settings is not None:
        check_output(settings, flag="--settings", inputs={"--data": data}, force=True)
        if Path(settings).exists():
            config, display = load(settings, has_gt=True)
    session = ReplaySession.open(
        data, config=config, source=source, support_plane=support_plane, frame_cache_mb=frame_cache_mb
    )
    if display is not None:
        display = display.clamped(has_gt=session.has_gt)
    app = App(session, host=host, port=port, config=session.config, display=display, settings_path=settings)
    print(f"KineDepth-Viz: http://{host}:{app.port} ({len(session)} frames, {session.fps:g} fps)", flush=True)
    if session.plane_obs is not None:
        pl = session.plane_obs.plane
        print(
            f"support plane z = {pl.top_z:g} m over x, y = {pl.region_xy_m}: Observations keypoints+plane offered",
            flush=True,
        )
    try:
        app.run()
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
