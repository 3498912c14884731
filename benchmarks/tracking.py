"""Does Lucas-Kanade refinement of the keypoint pixels help under a perturbed extrinsic calibration?

The true camera renders the images (``sim.generate.Simulation``, default scenario); the method
believes ``T_cam_base`` perturbed by a rotation of ``--rot-deg`` about a random axis and a
translation of ``--trans-m`` in a random direction (both drawn per seed, applied in the camera
frame). Observation sources compared (each feeds a ``kf`` and a ``kf_disparity``):

- ``true_camera``: kinematic projection with the true camera (the perfectly calibrated reference);
- ``kinematic``: kinematic projection with the believed camera;
- ``lk``: believed camera + ``LKKeypointTracker`` (anchor_gain 0), first frame = kinematic;
- ``lk_anchor``: as ``lk`` with anchor_gain 0.05;
- ``lk_true_init``: as ``lk`` but the first-frame pixels are the true projections (as if clicked
  by hand in the first image, the paper's CoTracker setup);
- ``lk_true_camera``: true camera + tracker (the tracker's own drift when nothing is wrong).

Metrics: (a) pixel error |γ - γ_true| against the true projection, over keypoint-frames visible
in the true camera; (b) keypoint depth error at the true keypoint pixels and scene error over
``TaskRegion`` (true camera), as in ``benchmark.run_trajectory``. Prints one JSON object.

    .venv/bin/python benchmarks/tracking.py [--seeds 6] [--frames 90] [--rot-deg 1] [--trans-m 0.01]

About 50 s on 2 idle cores (extrapolated from 80 frames in 6.7 s); 210 s measured on a loaded machine. With the
defaults, results are summarised in ``kinedepth_viz/tracking.py``'s module docstring (it does not help).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.pipeline import metric_depth
from kinedepth_viz.eval.metrics import TaskRegion, keypoint_abs_errors, scene_abs_error
from kinedepth_viz.observe.keypoints import KeypointProjector
from kinedepth_viz.observe.tracking import LKKeypointTracker, RefinedKeypointProjector
from kinedepth_viz.presets import make_method
from kinedepth_viz.robot.keypoint_spec import load_keypoint_spec
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.scenario import default_scenario, with_overrides

SOURCES = ("true_camera", "kinematic", "lk", "lk_anchor", "lk_true_init", "lk_true_camera")
ESTIMATORS = ("kf", "kf_disparity")
ANCHOR_GAIN = 0.05


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def perturbed(camera: PinholeCamera, rot_rad: float, trans_m: float, rng: np.random.Generator) -> PinholeCamera:
    """The camera with T_cam_base premultiplied by a random rotation and translation of given size."""
    d = np.eye(4)
    d[:3, :3] = _rotation(rng.normal(size=3), rot_rad)
    t = rng.normal(size=3)
    d[:3, 3] = trans_m * t / np.linalg.norm(t)
    return PinholeCamera(K=camera.K, width=camera.width, height=camera.height, T_cam_base=d @ camera.T_cam_base)


def run_seed(seed: int, frames: int, rot_deg: float, trans_m: float, lk: dict) -> dict:
    sim = Simulation(with_overrides(default_scenario(), frames=frames, seed=seed))
    spec = load_keypoint_spec(sim.keypoints_path(), link_names=sim.robot.link_names)
    projector = KeypointProjector(sim.robot, spec)
    true_cam = sim.camera
    bel_cam = perturbed(true_cam, np.deg2rad(rot_deg), trans_m, np.random.default_rng([seed, 7]))
    refiners = {
        "lk": RefinedKeypointProjector(projector, LKKeypointTracker(**lk)),
        "lk_anchor": RefinedKeypointProjector(projector, LKKeypointTracker(**{**lk, "anchor_gain": ANCHOR_GAIN})),
        "lk_true_init": RefinedKeypointProjector(projector, LKKeypointTracker(**lk)),
        "lk_true_camera": RefinedKeypointProjector(projector, LKKeypointTracker(**lk)),
    }
    est = {(s, e): make_method(e)[0] for s in SOURCES for e in ESTIMATORS}
    for x in est.values():
        x.reset()
    region = TaskRegion()
    T, M = len(sim), len(spec)
    px = {s: np.full((T, M), np.nan) for s in SOURCES}
    ok = {s: np.full((T, M), np.nan) for s in refiners}
    kp = {k: np.full((T, M), np.nan) for k in est}
    scene = {k: np.full(T, np.nan) for k in est}
    for i, frame in enumerate(sim):
        obs_true = projector.observe(frame.q, true_cam, frame.depth_rel)
        obs_bel = projector.observe(frame.q, bel_cam, frame.depth_rel)
        if i == 0:
            for r in refiners.values():
                r.reset()
            refiners["lk_true_init"].reset(obs_true.uv_proj_px)
        obs = {"true_camera": obs_true, "kinematic": obs_bel}
        for s, r in refiners.items():
            base, cam = (obs_true, true_cam) if s == "lk_true_camera" else (obs_bel, bel_cam)
            obs[s] = r.refine(base, cam, frame.rgb, frame.depth_rel)
            ok[s][i] = np.where(obs_true.visible, r.last_ok, np.nan)
        for s in SOURCES:
            e = np.linalg.norm(obs[s].uv_proj_px - obs_true.uv_proj_px, axis=1)  # γ, not the pixel r is read at
            px[s][i] = np.where(obs_true.visible, e, np.nan)
        mask = region.mask(true_cam, frame.depth_gt_m)
        for (s, e), x in est.items():
            pred, _ = metric_depth(frame.depth_rel, x.step(obs[s]))
            kp[(s, e)][i] = keypoint_abs_errors(pred, frame.depth_gt_m, obs_true.uv_px, obs_true.visible)
            scene[(s, e)][i] = scene_abs_error(pred, frame.depth_gt_m, mask)[0]
    return {"px": px, "ok": ok, "kp": kp, "scene": scene}


def _f(x: float) -> float | None:
    return None if not np.isfinite(x) else round(float(x), 5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--rot-deg", type=float, default=1.0)
    ap.add_argument("--trans-m", type=float, default=0.01)
    ap.add_argument("--win-size", type=int, default=21, help="LKKeypointTracker win_size")
    ap.add_argument("--max-level", type=int, default=3, help="LKKeypointTracker max_level")
    ap.add_argument("--fb-threshold-px", type=float, default=1.0, help="LKKeypointTracker fb_threshold_px")
    ap.add_argument("--max-offset-px", type=float, default=20.0, help="LKKeypointTracker max_offset_px")
    ap.add_argument("--min-eig", type=float, default=1e-4, help="LKKeypointTracker min_eig_threshold")
    a = ap.parse_args()
    lk = {
        "win_size": a.win_size,
        "max_level": a.max_level,
        "fb_threshold_px": a.fb_threshold_px,
        "max_offset_px": a.max_offset_px,
        "min_eig_threshold": a.min_eig,
    }
    t0 = time.perf_counter()
    runs = [run_seed(s, a.frames, a.rot_deg, a.trans_m, lk) for s in range(a.first_seed, a.first_seed + a.seeds)]
    q = a.frames // 4
    pixel: dict = {}
    for s in SOURCES:
        allp = np.concatenate([r["px"][s].ravel() for r in runs])
        allp = allp[np.isfinite(allp)]
        first = np.concatenate([r["px"][s][:q].ravel() for r in runs])
        last = np.concatenate([r["px"][s][-q:].ravel() for r in runs])
        pixel[s] = {
            "mean_px": _f(allp.mean()),
            "median_px": _f(np.median(allp)),
            "p90_px": _f(np.percentile(allp, 90)),
            "mean_first_quarter_px": _f(np.nanmean(first)),
            "mean_last_quarter_px": _f(np.nanmean(last)),
            "per_seed_mean_px": [_f(np.nanmean(r["px"][s])) for r in runs],
        }
        if s in runs[0]["ok"]:
            oks = np.concatenate([r["ok"][s].ravel() for r in runs])
            pixel[s]["track_accepted_fraction"] = _f(np.nanmean(oks))
    depth: dict = {}
    for e in ESTIMATORS:
        depth[e] = {}
        for s in SOURCES:
            kp_seed = [np.nanmean(r["kp"][(s, e)]) for r in runs]
            sc_seed = [np.nanmean(r["scene"][(s, e)]) for r in runs]
            depth[e][s] = {
                "keypoint_error_m": _f(np.mean(kp_seed)),
                "keypoint_error_std_over_seeds_m": _f(np.std(kp_seed)),
                "scene_error_m": _f(np.mean(sc_seed)),
                "scene_error_std_over_seeds_m": _f(np.std(sc_seed)),
                "per_seed_scene_error_m": [_f(x) for x in sc_seed],
            }
    print(
        json.dumps(
            {
                "seeds": list(range(a.first_seed, a.first_seed + a.seeds)),
                "frames": a.frames,
                "perturbation": {"rot_deg": a.rot_deg, "trans_m": a.trans_m},
                "tracker": lk,
                "anchor_gain": ANCHOR_GAIN,
                "pixel_error_vs_true_projection": pixel,
                "depth_error": depth,
                "seconds": round(time.perf_counter() - t0, 1),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
