"""``kinedepth-viz serve``: the browser app replaying a recording with live metric depth."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from .common import (
    APP_METHODS,
    CliError,
    Subcommand,
    add_config,
    add_force,
    add_method,
    add_server,
    add_support_plane,
    config_method,
)
from .mde_flags import add_mde, mde_source

APP_OPTIONS: tuple[str, ...] = ("sigma0", "sigma_t", "sigma_o", "regressor")
"""Options of a ``--config`` method that the app's controls hold (``app.config.EstimatorConfig``)."""


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``serve``."""
    from ..app.config import METHODS
    from ..app.reader import DEFAULT_CACHE_MB

    p.add_argument("--data", type=str, required=True, help="recording folder to replay")
    add_method(p, APP_METHODS, default="kf", help=f"estimator: {', '.join(METHODS)}")
    add_config(p, use="the app's starting estimator and Σ (replaces --method; tune --best-config writes one)")
    add_server(p)
    add_support_plane(p, use=": offers Observations keypoints+plane")
    add_mde(p)
    p.add_argument(
        "--recover",
        action="store_true",
        help="--data is DIR.partial, left by a serve-live --record session that did not stop cleanly: turn its "
        "complete frames into the recording DIR (a frame written only in part is dropped, never the rest), then serve it",
    )
    add_force(p, what="the recording DIR that --recover writes")
    p.add_argument(
        "--settings",
        type=str,
        default=None,
        metavar="FILE",
        help="settings JSON to start from if it exists (method, Σ, colours, ...); the app's Save settings writes it",
    )
    p.add_argument(
        "--frame-cache-mb",
        type=_cache_mb,
        default=DEFAULT_CACHE_MB,
        metavar="MB",
        help=f"memory for frames kept between passes (default {DEFAULT_CACHE_MB:g} MiB; 0: decode every frame): "
        "decoding a recording's PNGs is most of a replay's CPU, so what playback draws of each frame (its "
        "display frame, ~0.6 MB at 1280x720) is kept first and decoded frames in what is left",
    )


def _cache_mb(text: str) -> float:
    """``--frame-cache-mb``: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def _scenario_plane(data: str):  # -> SupportPlane | None
    """A simulator recording's table top (offered as keypoints+plane), None for other recordings."""
    from ..io.recording.reader import Recording
    from ..sim.scenario import recording_support_plane

    try:
        return recording_support_plane(Recording.open(data).meta.scenario_toml, source=data)
    except Exception:  # a real recording, or one that does not open: serve says why, or goes on without
        return None


def recover(data: str, *, force: bool) -> object:  # -> Path
    """``--recover``: the recording made of ``data`` (``X.partial``); prints what was kept and dropped."""
    from ..io.recording.journal import partial_and_target, recover_partial
    from ..io.recording.writer import check_recording_target

    partial, target = partial_and_target(data)
    check_recording_target(target, flag="--recover", inputs={"--data": partial}, force=force)
    rep = recover_partial(partial, force=force)
    for line in rep.dropped:
        print(f"note: dropped {line}", file=sys.stderr)
    print(f"recovered {rep.num_frames} frames into {rep.path} ({len(rep.dropped)} dropped)", file=sys.stderr)
    return rep.path


def app_config(path: str, spec: Any) -> Any:  # (presets.MethodSpec) -> app.config.EstimatorConfig
    """The app's ``EstimatorConfig`` of a ``--config`` method; options the app has no control for: CliError."""
    from ..app.config import LOG10_RANGES, METHODS, OBSERVATIONS, EstimatorConfig

    opts = dict(spec.options)
    other = sorted(set(opts) - set(APP_OPTIONS))
    if spec.estimator not in METHODS or spec.observation not in OBSERVATIONS or other:
        why = f"option {other[0]!r}" if other else f"{spec.estimator} on {spec.observation}"
        raise CliError(f"--config {path}: the app has no control for {why} (it sets {', '.join(APP_OPTIONS)})")
    values = {k: float(v) if k != "regressor" else v for k, v in opts.items()}
    for k, v in values.items():
        lo, hi = LOG10_RANGES.get(k, (-math.inf, math.inf))
        if isinstance(v, float) and not (v > 0 and lo <= math.log10(v) <= hi):
            raise CliError(f"--config {path}: {k} = {v:g} is outside the app's range 1e{lo:g}..1e{hi:g}")
    return EstimatorConfig(method=spec.estimator, observations=spec.observation, anchor=spec.anchored, **values)


def run(args: argparse.Namespace) -> int:
    """Runs ``serve`` until Ctrl-C."""
    from ..app.serve import serve

    loaded = config_method(args)
    config = app_config(args.config, loaded[1]) if loaded else None
    if args.recover:
        args.data = str(recover(args.data, force=args.force))
    plane = args.support_plane if args.support_plane is not None else _scenario_plane(args.data)
    serve(
        args.data,
        method=args.method,
        host=args.host,
        port=args.port,
        source=mde_source(args.data, args.mde),
        support_plane=plane,
        config=config,
        settings=args.settings,
        frame_cache_mb=args.frame_cache_mb,
    )
    return 0


COMMAND = Subcommand("the browser app: replay a recording with live metric depth", add_args, run)
