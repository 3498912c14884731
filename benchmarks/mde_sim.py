"""Benchmark of the simulated MDE: ms per predict() and AbsRel after disparity alignment, as JSON.

Run: .venv/bin/python benchmarks/mde_sim.py [--frames N] [--seeds S]
Scene: the analytic tabletop of tests/sim/test_mde_sim.py (table, boxes, cylinders, glass, thin pole, wall).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from test_mde_sim import SEG_GLASS, tabletop_camera, tabletop_scene  # noqa: E402

from kinedepth_viz.eval.metrics import aligned_abs_rel
from kinedepth_viz.sim.mde_sim import MdeErrorParams, SimulatedMde


def bench(width: int, height: int, frames: int, *, with_masks: bool, seeds: int) -> dict:
    cam = tabletop_camera(width, height)
    depth, seg = tabletop_scene(cam)
    behind, _ = tabletop_scene(cam, exclude=(SEG_GLASS,))
    kwargs = dict(seg=seg, transparent_mask=seg == SEG_GLASS, behind_depth_m=behind) if with_masks else {}
    times, errs = [], []
    for seed in range(seeds):
        mde = SimulatedMde(MdeErrorParams(), seed=seed, image_size=(height, width))
        for _ in range(3):  # warm-up (allocations, cv2 thread pool)
            mde.predict(depth, **kwargs)
        mde.reset()
        for _ in range(frames):
            t0 = time.perf_counter()
            out = mde.predict(depth, **kwargs)
            times.append(time.perf_counter() - t0)
            errs.append(aligned_abs_rel(out, depth)[0])
    t = np.array(times) * 1e3
    return {
        "size": f"{width}x{height}",
        "inputs": "depth+seg+transparent_mask+behind_depth" if with_masks else "depth only",
        "ms_per_predict_median": round(float(np.median(t)), 3),
        "ms_per_predict_p90": round(float(np.percentile(t, 90)), 3),
        "abs_rel_aligned_mean": round(float(np.mean(errs)), 4),
        "abs_rel_aligned_std": round(float(np.std(errs)), 4),  # over frames and seeds
        "frames": frames,
        "seeds": seeds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=25, help="frames per seed")
    ap.add_argument("--seeds", type=int, default=20, help="independent MDE seeds (the bias field drifts slowly)")
    args = ap.parse_args()
    sizes = ((320, 240), (640, 480))
    results = [bench(w, h, args.frames, with_masks=m, seeds=args.seeds) for (w, h) in sizes for m in (True, False)]
    print(json.dumps({"benchmark": "mde_sim", "results": results}, indent=2))


if __name__ == "__main__":
    main()
