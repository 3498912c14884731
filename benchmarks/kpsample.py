"""How far is r(γ^i) from the robot's own depth with a perfect depth model, and what does reading it cost?

Frames of the default scenario (``sim.generate.Simulation``'s renderer; the simulated depth model is
not run) with a *perfect* depth model, r = 1/Z_gt exactly (0 where no surface). For every visible
keypoint the residual |1/r - o^i| would be 0 if r were read at the surface point o^i measures.
Compared: ``KeypointProjector``'s ``rel_sampling="bilinear"`` (r interpolated at γ^i, o^i along
γ^i's ray) and ``"interior_nearest"`` (the default: nearest interior pixel centre near γ^i, r and
o^i both at that pixel; ``observe.rel_sampling``). Residuals that stay under the new rule come from
what the projector does not model: a scene object in front of the arm at that pixel (``occluded``:
the render's segmentation there is not a robot link).

Cost: wall-clock ms of ``KeypointProjector.observe`` per frame, both rules on the same frames
(interleaved, so machine load hits both alike): ``observe_ms_per_frame`` includes re-posing the
robot (the BVH rebuild), ``observe_ms_same_pose`` is a second call at the same pose (ray casts,
pixel search and sampling only), which isolates what the rule itself costs.

    .venv/bin/python benchmarks/kpsample.py [--seeds 4] [--frames 90] [--width 320 --height 240]

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from kinedepth_viz.observe.keypoints import KeypointProjector
from kinedepth_viz.robot.keypoint_spec import load_keypoint_spec
from kinedepth_viz.robot.model import default_robot
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.scenario import default_scenario, with_overrides

MODES = ("bilinear", "interior_nearest")


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"n": 0}
    return {
        "n": int(err.size),
        "max_m": float(err.max()),
        "p95_m": float(np.percentile(err, 95)),
        "p99_m": float(np.percentile(err, 99)),
        "mean_m": float(err.mean()),
        "median_m": float(np.median(err)),
        "n_over_1cm": int((err > 0.01).sum()),
        "n_over_5cm": int((err > 0.05).sum()),
    }


def _ms(t: list) -> dict:
    return {"mean": float(np.mean(t)), "median": float(np.median(t)), "p95": float(np.percentile(t, 95))}


def run(seeds: list[int], frames: int, width: int, height: int) -> dict:
    robot = default_robot()
    err: dict[str, list] = {m: [] for m in MODES}
    occluded: dict[str, list] = {m: [] for m in MODES}
    ms: dict[str, list] = {m: [] for m in MODES}
    ms_same: dict[str, list] = {m: [] for m in MODES}
    both: dict[str, list] = {m: [] for m in MODES}
    n_candidates = 0
    for seed in seeds:
        sim = Simulation(
            with_overrides(default_scenario(), frames=frames, seed=seed, width=width, height=height), robot=robot
        )
        spec = load_keypoint_spec(sim.keypoints_path(), link_names=robot.link_names)
        proj = {m: KeypointProjector(robot, spec, rel_sampling=m) for m in MODES}
        robot_ids = np.array([sid for sid, name in sim.scene.seg_labels.items() if name in robot.link_names])
        tr = sim.trajectory
        for i in range(len(sim)):
            out = sim.renderer.render(tr.q[i], {name: T[i] for name, T in tr.object_poses.items()})
            with np.errstate(divide="ignore"):
                rel = (1.0 / out.depth_m).astype(np.float32)  # the perfect depth model; 0 where no surface
            obs = {}
            for m in MODES if i % 2 == 0 else MODES[::-1]:
                t0 = time.perf_counter()
                obs[m] = proj[m].observe(tr.q[i], sim.camera, rel)
                ms[m].append(1e3 * (time.perf_counter() - t0))
                t0 = time.perf_counter()
                proj[m].observe(tr.q[i], sim.camera, rel)
                ms_same[m].append(1e3 * (time.perf_counter() - t0))
            vis_both = obs["bilinear"].visible & obs["interior_nearest"].visible
            n_candidates += int(obs["bilinear"].visible.sum())
            for m, o in obs.items():
                v = o.visible
                with np.errstate(divide="ignore"):
                    e = np.abs(1.0 / o.rel - o.depth_m)
                err[m].append(e[v])
                both[m].append(e[vis_both])
                col, row = np.floor(o.uv_px[v] + 0.5).astype(int).T
                occluded[m].append(~np.isin(out.seg[row, col], robot_ids))
    res = {}
    for m in MODES:
        e, occ = np.concatenate(err[m]), np.concatenate(occluded[m])
        res[m] = {
            "all_visible": _stats(e),
            "visible_in_both_modes": _stats(np.concatenate(both[m])),
            "robot_pixels_only": _stats(e[~occ]),
            "n_occluded_by_scene_object": int(occ.sum()),
            "observe_ms_per_frame": _ms(ms[m]),
            "observe_ms_same_pose": _ms(ms_same[m]),
        }
    return {
        "scenario": "default",
        "seeds": seeds,
        "frames_per_seed": frames,
        "image": [width, height],
        "depth_model": "perfect: r = 1 / depth_gt_m (float32), 0 where no surface",
        "visible_keypoint_frames_bilinear_rules_1_3": n_candidates,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
        "modes": res,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    a = ap.parse_args()
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    print(json.dumps(run(seeds, a.frames, a.width, a.height), indent=1))


if __name__ == "__main__":
    main()
