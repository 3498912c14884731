"""The app's Auto-tune Σ on a recording: how long it takes and what it finds (the 60 s target of docs/tuning.md).

Opens the recording as ``serve`` does (``app.session.ReplaySession``), runs ``app.autotune.AutoTune``
(held-out objective, no ground truth) with ``kf`` from the paper's setting, and prints one JSON object:
the wall time (observing the keypoints of every frame included), the best setting, its held-out error
beside the paper setting's and, where the recording has GT, the GT scene error of both
(``tune.objective.score_recording``).

    .venv/bin/python benchmarks/autotune.py [--data demo_data/panda_random] [--trials 40] [--method kf]
"""

from __future__ import annotations

import argparse
import json
import time

from kinedepth_viz.app.autotune import AutoTune
from kinedepth_viz.app.config import EstimatorConfig
from kinedepth_viz.app.session import ReplaySession
from kinedepth_viz.presets import METHODS
from kinedepth_viz.tune.data import load_recording
from kinedepth_viz.tune.objective import make_tuned, score_recording


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="demo_data/panda_random")
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--method", default="kf", choices=("kf", "kf_disparity"))
    args = ap.parse_args()
    session = ReplaySession.open(args.data)
    try:
        tuner = AutoTune(session)
        t0 = time.perf_counter()
        tuner.start(EstimatorConfig(method=args.method), trials=args.trials)
        s = tuner.wait(600)
        wall = time.perf_counter() - t0
    finally:
        session.close()
    out = {
        "data": args.data,
        "frames": len(session),
        "method": args.method,
        "trials": args.trials,
        "state": s.state,
        "wall_s": round(wall, 1),
        "best": s.best,
        "heldout_paper_m": s.current_value,
    }
    if s.best is not None:
        rec = load_recording(args.data)
        if rec.has_gt:
            spec = METHODS[args.method]
            out["scene_error_paper_m"] = score_recording(rec, spec, heldout=False).scene_error_m
            out["scene_error_best_m"] = score_recording(rec, make_tuned(spec, s.best), heldout=False).scene_error_m
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
