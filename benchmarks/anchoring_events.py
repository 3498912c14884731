"""Static-scene anchoring under scene events (issue 16): a moved object, a person walking in, a camera bump.

For each seed the default scenario is run without an event and with each event of ``sim.events.EVENTS``
(the same joint trajectory and depth-model streams), and every method scored as in Table I. Printed as
one JSON object:

- ``scene_cm``: per event and method, mean ± std over the seeds of each run's mean scene error, cm;
- ``ratio_to_static``: per event and method, the mean over seeds of (event run / same seed without
  the event), over the whole run; for the camera bumps also over the frames from the bump + 30 on
  (``after_bump_30``), the recovery the issue asks for (target <= 1.1 with a moving object, <= 1.1
  30 frames after a bump, for the anchored preset);
- ``ratio_stats``: the same ratios with their uncertainty over seeds, per event, method and window: the
  per-seed list, mean (= ``ratio_to_static``), a t and a bootstrap 95 % interval of the mean, median, and
  the pooled ratio (sum over seeds of the event runs' error / the same without the event) with a bootstrap
  interval (``intervals`` in the output says exactly how; ``eval.intervals``);
- ``scene_cm_per_seed``: each seed's mean scene error per event and method, cm;
- ``pooled_by_frames``: for the bumps, the pooled ratio over frame windows before, at and after the bump
  (frames a..b inclusive): whether an excess decays (a slow recovery) or grows;
- ``anchor``: the anchoring stage's own account of each event run (``TrajectoryScores.anchoring``, the
  fits the anchored presets stepped on): frames re-anchored, frames unavailable, the median inlier
  fraction before, during and after the event.

``camera_bump`` leaves the calibration stale (docs/simulator.md, "Scene events"), so after it every
method projects the keypoints with the old camera: part of any method's change is that, not anchoring.
``camera_bump_recalibrated`` is the same bump with the new pose given to the software: what remains is the
depth model's changed view, the anchoring's own recovery.

``--keep-frozen`` is a diagnostic: the simulated depth model keeps its frozen errors at a bump
(``SimulatedMde.redraw_frozen`` is made a no-op in this process and its workers), so what remains is
the camera's motion alone; the simulator itself always redraws them (docs/simulator.md).

    .venv/bin/python benchmarks/anchoring_events.py [--seeds 0 1 ...] [--frames 90] [--workers 2] [--events NAME ...]
        [--keep-frozen] [--methods NAME ...] [--runs-out RUNS.json] [--runs-in RUNS.json ...]

``--runs-out`` saves every run's per-frame scores; ``--runs-in`` reuses them (only missing runs are
computed; ``runs_computed`` / ``runs_reused`` in the output), e.g. the runs without an event for a
``--keep-frozen`` run on the same seeds (without a bump nothing is redrawn, so they are the same).
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import time

import numpy as np

from kinedepth_viz.eval.benchmark import run_trajectory
from kinedepth_viz.eval.intervals import bootstrap_mean_interval, pooled_ratio_interval, t_mean_interval
from kinedepth_viz.eval.parallel import map_tasks

METHODS = ("kf_disparity_anchored", "kf_anchored", "kf_disparity_gated", "kf_disparity_slow", "affine")
EVENTS = ("none", "object_moved", "person", "camera_bump", "camera_bump_recalibrated")
AFTER_BUMP = 30


def _task(args: tuple[int, int, str, bool, tuple[str, ...]]) -> dict:
    seed, frames, event, keep_frozen, methods = args
    from kinedepth_viz.sim.mde_sim import SimulatedMde

    redraw = SimulatedMde.redraw_frozen
    if keep_frozen:  # diagnostic only (module doc), undone below
        SimulatedMde.redraw_frozen = lambda self: None
    try:
        tr = run_trajectory(seed, methods, frames=frames, events=() if event == "none" else (event,))
    finally:
        SimulatedMde.redraw_frozen = redraw
    return {
        "seed": seed,
        "event": event,
        "keep_frozen": keep_frozen,
        "scene_m": {m: t.scene_error_m.tolist() for m, t in tr.scores.methods.items()},
        "anchor": {
            "reanchored_frames": tr.anchoring.frames("reanchored"),
            "unavailable_frames": tr.anchoring.frames("unavailable"),
            "inlier_frac": tr.anchoring.inlier_frac.tolist(),
        },
    }


def _event_window(event: str, frames: int) -> tuple[int, int]:
    """The frames during which the event happens (from the event's own scenario fields)."""
    from kinedepth_viz.sim.events import apply_events
    from kinedepth_viz.sim.scenario import default_scenario, with_overrides

    sc = apply_events(with_overrides(default_scenario(), frames=frames), (event,))
    if event.startswith("camera_bump"):
        k = sc.camera.bump.frame
        return k, k + 1
    slides = [o.slide for o in sc.objects if getattr(o, "slide", None) is not None]
    return min(s.frames[0] for s in slides), max(s.frames[1] for s in slides)


INTERVALS = (
    "ratio_stats: per seed s, ratio_s = mean over the window's frames of the event run's scene error / the same "
    "for the same seed's run without the event. mean_ci95_t: Student's t 95 % interval of the mean of ratio_s "
    "over seeds; mean_ci95_bootstrap: percentile bootstrap 95 % interval of that mean (seeds resampled with "
    "replacement, 10000 resamples, numpy default_rng(0)); pooled: sum over seeds of the event run's window "
    "mean / the same sum without the event (each seed's frames weigh alike; less dominated by one seed whose "
    "undisturbed error is small), pooled_ci95_bootstrap: its percentile bootstrap interval (seed pairs "
    "resampled, same generator). seeds_at_most_1_10: how many seeds' ratio is <= 1.10 (the issue's bump "
    "target, per seed)."
)


def _ratio_stats(ev: np.ndarray, base: np.ndarray) -> dict:
    """Per-seed window means with and without the event (cm) -> the ratio's per-seed list, mean, intervals."""
    r = ev / base
    pooled, pooled_ci = pooled_ratio_interval(ev, base)
    rnd = lambda v: round(float(v), 3)  # noqa: E731
    return {
        "per_seed": [rnd(v) for v in r],
        "mean": rnd(r.mean()),
        "mean_ci95_t": [rnd(v) for v in t_mean_interval(r)] if r.size > 1 else None,
        "mean_ci95_bootstrap": [rnd(v) for v in bootstrap_mean_interval(r)],
        "median": rnd(np.median(r)),
        "pooled": rnd(pooled),
        "pooled_ci95_bootstrap": [rnd(v) for v in pooled_ci],
        "seeds_at_most_1_10": int(np.sum(r <= 1.10)),
    }


def _load_runs(paths: list[str], frames: int, keep_frozen: bool, methods: tuple[str, ...]) -> dict:
    """The runs saved by ``--runs-out`` that this invocation may reuse (those that scored every one of
    ``methods``), keyed by (event, seed)."""
    runs: dict = {}
    for p in paths:
        with (gzip.open if p.endswith(".gz") else open)(p, "rt") as f:
            saved = json.load(f)
        if saved["frames"] != frames:
            raise SystemExit(f"{p}: saved with --frames {saved['frames']}, not {frames}")
        for r in saved["runs"]:
            if (r["event"] == "none" or r["keep_frozen"] == keep_frozen) and set(methods) <= set(r["scene_m"]):
                runs[(r["event"], r["seed"])] = r
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(8)))
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--events", nargs="+", default=list(EVENTS[1:]), choices=EVENTS[1:], help="events to run")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), help="presets run (default: %(default)s)")
    parser.add_argument(
        "--keep-frozen", action="store_true", help="diagnostic: no redraw of the depth model's frozen errors at a bump"
    )
    parser.add_argument(
        "--runs-out",
        help="also save every run's per-frame scores here (JSON; gzipped if it ends in .gz), for --runs-in",
    )
    parser.add_argument(
        "--runs-in",
        nargs="+",
        default=[],
        help="reuse the runs saved by --runs-out (same frames; a bump run only with the same --keep-frozen; "
        "a run without an event is the same either way; a run that scored every --methods): only the missing runs are computed",
    )
    args = parser.parse_args()
    events = ("none", *args.events)
    t0 = time.perf_counter()
    runs = _load_runs(args.runs_in, args.frames, args.keep_frozen, tuple(args.methods))
    tasks = [
        (s, args.frames, e, args.keep_frozen, tuple(args.methods))
        for e in events
        for s in args.seeds
        if (e, s) not in runs
    ]
    runs.update({(r["event"], r["seed"]): r for r in map_tasks(_task, tasks, workers=args.workers, progress=True)})
    if args.runs_out:
        with (gzip.open if args.runs_out.endswith(".gz") else open)(args.runs_out, "wt") as f:
            json.dump({"frames": args.frames, "runs": list(runs.values())}, f)
    names = list(runs[("none", args.seeds[0])]["scene_m"])
    out: dict = {"scene_cm": {}, "ratio_to_static": {}, "ratio_stats": {}, "scene_cm_per_seed": {}, "anchor": {}}

    def window_means(e: str, m: str, window: slice) -> np.ndarray:
        return np.array([np.nanmean(runs[(e, s)]["scene_m"][m][window]) for s in args.seeds]) * 100

    for e in events:
        per = {m: window_means(e, m, slice(None)) for m in names}
        out["scene_cm"][e] = {m: [round(float(v.mean()), 2), round(float(v.std(ddof=1)), 2)] for m, v in per.items()}
        out["scene_cm_per_seed"][e] = {m: [round(float(x), 3) for x in v] for m, v in per.items()}
        if e == "none":
            continue
        lo, hi = _event_window(e, args.frames)
        windows = {"whole_run": slice(None)}
        if e.startswith("camera_bump"):
            windows[f"after_bump_{AFTER_BUMP}"] = slice(lo + AFTER_BUMP, None)
        stats = {
            m: {w: _ratio_stats(window_means(e, m, sl), window_means("none", m, sl)) for w, sl in windows.items()}
            for m in names
        }
        out["ratio_stats"][e] = stats
        out["ratio_to_static"][e] = {m: {w: st["mean"] for w, st in stats[m].items()} for m in names}
        if e.startswith("camera_bump"):  # how the pooled ratio evolves after the bump: recovery, or growth
            edges = [
                (0, lo),
                (lo, lo + 1),
                (lo + 1, lo + 15),
                (lo + 15, lo + AFTER_BUMP),
                (lo + AFTER_BUMP, args.frames),
            ]
            out.setdefault("pooled_by_frames", {})[e] = {
                m: {
                    f"{a}..{b - 1}": round(
                        float(window_means(e, m, slice(a, b)).sum() / window_means("none", m, slice(a, b)).sum()), 3
                    )
                    for a, b in edges
                    if a < b <= args.frames
                }
                for m in names
            }
        logs = [runs[(e, s)]["anchor"] for s in args.seeds]
        inl = np.array([lg["inlier_frac"] for lg in logs])
        out["anchor"][e] = {
            "event_frames": [lo, hi],
            "reanchored_frames_per_seed": [lg["reanchored_frames"] for lg in logs],
            "unavailable_frames_total": int(sum(len(lg["unavailable_frames"]) for lg in logs)),
            "median_inlier_frac_before_during_after": [
                round(float(np.nanmedian(inl[:, 1:lo])), 3) if lo > 1 else None,
                round(float(np.nanmedian(inl[:, lo:hi])), 3),
                round(float(np.nanmedian(inl[:, hi:])), 3) if hi < args.frames else None,
            ],
        }
    print(
        json.dumps(
            {
                "benchmark": "anchoring_events",
                "seeds": args.seeds,
                "frames": args.frames,
                "keep_frozen": args.keep_frozen,
                "methods": list(args.methods),
                "cpu_count": os.cpu_count(),
                "wall_s": round(time.perf_counter() - t0, 1),
                "runs_computed": len(tasks),
                "runs_reused": len(events) * len(args.seeds) - len(tasks),
                "intervals": INTERVALS,
                **out,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
