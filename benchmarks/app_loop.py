"""Serve-loop frame rate with one client connected (a plain websocket client draining messages).

For each (method, recording): start the app on a free port, connect a websocket client with viser's
subprotocol, wait for the background re-run (so it does not share the CPU), then let the loop run
unthrottled (playback speed x8 of the recording's fps) for ``--frames`` frames. Prints JSON with, per run,
the mean ms of each stage (``app.frame_data.STAGES`` + the app's "images" and "send") and, measured right
after it in the same process, a bare viser loop sending the same payload (the last frame's cloud, its
colours and the robot's joint frames, same precision) to the same kind of client: ``ratio_to_bare`` is the
app's fps over the bare loop's. ``--second kf_disparity_slow`` runs side by side. The machine's load
(``os.getloadavg`` and ``uptime``) is recorded before and after: the machine may be shared.

    .venv/bin/python benchmarks/app_loop.py --data /tmp/rec320 /tmp/rec640 --methods kf hybrid
    .venv/bin/python benchmarks/app_loop.py --data /tmp/rec1280 --methods kf --second kf_disparity_slow

Without ``--data`` it simulates 640x480 and 1280x720 recordings (``kinedepth-viz generate``) first.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def drain(url: str, stop: threading.Event, counter: dict) -> None:
    """Connect like a browser (subprotocol viser-v<version>) and read every message."""
    import viser
    import websockets

    async def main() -> None:
        async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
            counter["connected"] = True
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), timeout=0.2)
                except TimeoutError:
                    continue
                counter["bytes"] += len(msg)
                counter["messages"] += 1

    try:
        asyncio.run(main())
    except websockets.exceptions.ConnectionClosed:
        pass  # the server stopped first


def bare_loop(points, colors, precision: str, poses: int, frames: int) -> dict:
    """A bare viser loop: one point cloud (``points``, ``colors``) and ``poses`` frame nodes updated per frame,
    to one draining client, unthrottled. The points alternate between two copies so every frame changes."""
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    stop = threading.Event()
    counter = {"bytes": 0, "messages": 0, "connected": False}
    client = threading.Thread(target=drain, args=(f"ws://127.0.0.1:{server.get_port()}", stop, counter), daemon=True)
    try:
        cloud = server.scene.add_point_cloud("/c", points, colors, point_size=0.006, precision=precision)
        nodes = [server.scene.add_frame(f"/f{k}", show_axes=False) for k in range(poses)]
        client.start()
        t0 = time.perf_counter()
        while not counter["connected"] and time.perf_counter() - t0 < 20:
            time.sleep(0.05)
        time.sleep(0.5)
        alt = [np.ascontiguousarray(points), np.ascontiguousarray(points + np.float32(1e-3))]
        t0 = time.perf_counter()
        for i in range(frames):
            with server.atomic():
                cloud.points = alt[i % 2]
                cloud.colors = colors
                for k, h in enumerate(nodes):
                    h.position = (0.0, 0.0, 0.001 * ((i + k) % 7))
        wall = time.perf_counter() - t0
        return {"fps": frames / wall, "points": int(len(points)), "precision": precision}
    finally:
        stop.set()
        server.stop()
        client.join(timeout=5)


def uptime() -> str:
    import subprocess

    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except Exception:  # noqa: BLE001 - a note only
        return ""


def measure(
    data: Path,
    method: str,
    frames: int,
    *,
    full_cloud: bool = False,
    second: str | None = None,
    cache_mb: float | None = None,
) -> dict:
    from kinedepth_viz.app.config import DisplayConfig, EstimatorConfig
    from kinedepth_viz.app.scene_view import cloud_payload
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    session = ReplaySession.open(data, config=EstimatorConfig(method=method), frame_cache_mb=cache_mb)
    # full_cloud: keep the no-surface pixels too (every strided pixel is a point, ~77k), the worst case.
    display = DisplayConfig(hide_rel_floor=False, max_depth_m=20.0) if full_cloud else DisplayConfig()
    if second:
        display = dataclasses.replace(display, second_method=second)
    app = App(session, port=0, config=EstimatorConfig(method=method), display=display)
    stop = threading.Event()
    counter = {"bytes": 0, "messages": 0, "connected": False}
    client = threading.Thread(target=drain, args=(f"ws://127.0.0.1:{app.port}", stop, counter), daemon=True)
    client.start()
    try:
        t0 = time.perf_counter()
        while not counter["connected"] and time.perf_counter() - t0 < 20:
            time.sleep(0.05)
        app.state.set_playing(False)
        rerun = app.tuner.wait(1, timeout=600)  # the startup re-run also fills the observation cache
        rerun_s = rerun.seconds if rerun is not None else None
        app.state.set_speed(8.0)
        app.state.set_playing(True)
        b0 = counter["bytes"]
        cache, shown = session.reader.cache, session.reader.display
        h0, m0, dh0, dm0 = cache.hits, cache.misses, shown.hits, shown.misses
        t0, c0 = time.perf_counter(), time.process_time()
        app.run(max_frames=frames)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        hits, misses = cache.hits - h0, cache.misses - m0
        display_hits, display_misses = shown.hits - dh0, shown.misses - dm0
        # A second re-run on the warm cache: what a slider change costs.
        t1 = time.perf_counter()
        gen = app.tuner.submit(EstimatorConfig(method=method, sigma_o=0.01))
        warm = app.tuner.wait(gen, timeout=600)
        warm_s = time.perf_counter() - t1
        cam = session.camera
        res = app.last_result
        bare = None
        if res is not None:
            pts, _, precision = cloud_payload(res.cloud_points)
            if res.second_points is not None:  # the same payload: both clouds in one array
                pts = np.concatenate([pts, cloud_payload(res.second_points)[0]])
                cols = np.concatenate([res.cloud_colors, np.zeros_like(res.second_points, dtype=np.uint8)])
            else:
                cols = res.cloud_colors
            bare = bare_loop(pts, cols, precision, len(app.scene.urdf._joint_frames), frames)
        fps = app.frames_shown / wall
        return {
            "method": method,
            "second": second,
            "full_cloud": full_cloud,
            "resolution": f"{cam.width}x{cam.height}",
            "frames": app.frames_shown,
            "failed": app.frames_failed,
            "fps": fps,
            "stage_ms": {k: round(v, 2) for k, v in app.stages.ms().items()},
            "bare_viser_fps": None if bare is None else bare["fps"],
            "ratio_to_bare": None if bare is None else fps / bare["fps"],
            "cloud_precision": None if bare is None else bare["precision"],
            # Process CPU (all threads, the websocket client included) per frame: less load-dependent.
            "cpu_ms_per_frame": 1e3 * cpu / max(app.frames_shown, 1),
            "cloud_points": int(len(app.last_result.cloud_points)) if app.last_result else 0,
            "mbytes_per_frame": (counter["bytes"] - b0) / 1e6 / max(app.frames_shown, 1),
            "recording_frames": len(session),
            # The reader's caches during the timed frames (app.reader): display frames first, decoded frames in
            # what they leave of the budget; 0 MB decodes every frame, as on a first pass over a recording.
            "cache_budget_mb": session.reader.budget / 2**20,
            "display_cache_hits": display_hits,
            "display_cache_misses": display_misses,
            "display_cache_used_mb": round(shown.nbytes / 2**20, 1),
            "frame_cache_mb": cache.max_bytes / 2**20,
            "frame_cache_hits": hits,
            "frame_cache_misses": misses,
            "frame_cache_used_mb": round(cache.nbytes / 2**20, 1),
            "first_rerun_s": rerun_s,
            "warm_rerun_s": warm_s if warm is not None else None,
        }
    finally:
        stop.set()
        app.stop()
        client.join(timeout=5)


def simulate(out: Path, width: int, height: int, frames: int) -> Path:
    from kinedepth_viz.cli.main import run

    if not out.exists():
        code = run(
            [
                "generate",
                "--out",
                str(out),
                "--frames",
                str(frames),
                "--width",
                str(width),
                "--height",
                str(height),
                "--no-progress",
            ]
        )
        if code != 0:
            raise SystemExit(f"generate failed ({code})")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="*", type=Path, default=None, help="recordings (default: simulate two)")
    ap.add_argument("--methods", nargs="*", default=["kf", "hybrid"])
    ap.add_argument(
        "--full-cloud",
        action="store_true",
        help="keep background pixels in the cloud (every strided pixel, ~77k points)",
    )
    ap.add_argument("--frames", type=int, default=60, help="frames to time per run")
    ap.add_argument("--second", default=None, help="a second method side by side (e.g. kf_disparity_slow)")
    ap.add_argument(
        "--frame-cache-mb",
        nargs="*",
        type=float,
        default=[0.0, None],
        help="decoded-frame budgets to run each case with (default: 0, i.e. decode every frame, then the app's "
        "default; the startup re-run fills the cache, so the default measures playback of cached frames)",
    )
    ap.add_argument("--sim-frames", type=int, default=60, help="frames of the simulated recordings")
    args = ap.parse_args()
    data = args.data
    if not data:
        tmp = Path(tempfile.gettempdir()) / "kinedepth_app_bench"
        data = [simulate(tmp / f"rec{w}", w, h, args.sim_frames) for w, h in ((640, 480), (1280, 720))]
    load0, up0 = os.getloadavg()[0], uptime()
    with contextlib.redirect_stdout(sys.stderr):  # viser's banners: stdout carries only the JSON
        results = [
            measure(d, m, args.frames, full_cloud=args.full_cloud, second=args.second, cache_mb=c)
            for d in data
            for m in args.methods
            for c in args.frame_cache_mb
        ]
    print(
        json.dumps(
            {
                "cpus": os.cpu_count(),
                "load_avg_1min_before": load0,
                "load_avg_1min_after": os.getloadavg()[0],
                "uptime_before": up0,
                "uptime_after": uptime(),
                "results": results,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
