"""Calibration check of the simulated MDE's profiles on a rendered scenario, printed as JSON.

Renders the scenario's frames once (ground-truth depth, segments, see-through mask, RGB) and runs
each profile's ``SimulatedMde`` on them with the seed ``generate`` would use, then reports:

- ``fit_percent``: the paper's curve-fit table, 100 R² of the GT depth predicted from r by each
  family, on the same pixels as ``kinedepth-viz fit-table``: the task region's pixels
  (``TaskRegion``) of every ``--stride``-th row and column with finite r and GT. ``per_frame`` is
  the mean over frames of one fit per frame; ``pooled`` one fit to all frames' samples (at most
  200k, drawn with seed 0, as ``fit_table`` does);
- ``abs_rel``: MiDaS evaluation, per frame least-squares scale and shift in disparity then
  mean |Z - Z_gt| / Z_gt, on the task region and on every pixel with a surface; ``delta1`` the
  fraction with max(Z/Z_gt, Z_gt/Z) < 1.25 (region);
- ``temporal``: the hidden per-frame scale/shift (flicker: std of the frame-to-frame change of
  log scale and of the shift without the jump frames; the jumps), and the static pixels (region
  pixels whose GT depth and segment never change, eroded by ``--static-margin-px``): the std of
  their relative disparity error after aligning each frame to the GT, the std of what is left after
  aligning frame t to frame 0 with one scale and shift, and the correlation of the error maps of
  frame 0 and frame t (1 = a spatial error frozen except for the global affine map);
- ``reference_perfect_model``: the same for every effect off (``MdeErrorParams.ideal()``): its
  poly2 - linear gap is what the scene's depth band allows without errors.

Targets of the calibrated profile (issue 11): per-frame poly2 in 92-98 %, >= 3 points above linear;
region AbsRel in 0.02-0.06 (DA-V2-Large, affine-aligned, NYUv2: 0.045).

    python benchmarks/mde_calibration.py [--scenario FILE] [--frames 90] [--seed 0]
        [--profile calibrated --profile harsh] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import json
import math

import cv2
import numpy as np

from kinedepth_viz.eval.metrics import TaskRegion, aligned_abs_rel, fit_percent
from kinedepth_viz.eval.recording_eval import PAPER_FIT_FAMILIES
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.mde_profiles import PROFILE_NAMES, resolve_profile
from kinedepth_viz.sim.mde_sim import MdeErrorParams, SimulatedMde
from kinedepth_viz.sim.scenario import default_scenario, load_scenario, with_overrides

FAMILIES = ("poly2", "linear", "rational", "power", "log", "gaussian", "inverse_affine")
assert set(PAPER_FIT_FAMILIES) <= set(FAMILIES)
MAX_POOLED = 200_000


def render(sim: Simulation) -> list[dict]:
    """Every frame's renderer output and task-region mask (what the MDE and the metrics need)."""
    region, tr, frames = TaskRegion(), sim.trajectory, []
    for i in range(len(sim)):
        out = sim.renderer.render(tr.q[i], {name: T[i] for name, T in tr.object_poses.items()})
        frames.append(
            {
                "depth": out.depth_m,
                "seg": out.seg,
                "rgb": out.rgb,
                "mask": out.see_through_mask if out.behind_depth_m is not None else None,
                "behind": out.behind_depth_m,
                "region": region.mask(sim.camera, out.depth_m),
            }
        )
    return frames


def static_pixels(frames: list[dict], margin_px: int) -> np.ndarray:
    """(H, W) bool: region pixels whose depth and segment are the same in every frame, away from change."""
    d0, s0 = frames[0]["depth"], frames[0]["seg"]
    same = np.ones(d0.shape, bool)
    for f in frames[1:]:
        same &= (f["depth"] == d0) & (f["seg"] == s0)
    k = 2 * margin_px + 1
    same = cv2.erode(same.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    return same & np.all([f["region"] for f in frames], axis=0)


def _affine(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    (a, b), *_ = np.linalg.lstsq(np.stack([x, np.ones_like(x)], axis=1), y, rcond=None)
    return float(a), float(b)


def evaluate(params, frames: list[dict], seed: int, static: np.ndarray, stride: int) -> dict:
    """Fit table, AbsRel and temporal statistics of one parameter set on the rendered frames."""
    mde = SimulatedMde(params, seed=seed, image_size=frames[0]["depth"].shape)
    per_frame: dict[str, list[float]] = {f: [] for f in FAMILIES}
    rs, zs, abs_rel, abs_rel_all, delta1, states, errs, rels = [], [], [], [], [], [], [], []
    d_static = 1.0 / frames[0]["depth"][static].astype(np.float64)
    for f in frames:
        rel = mde.predict(
            f["depth"], seg=f["seg"], transparent_mask=f["mask"], behind_depth_m=f["behind"], rgb=f["rgb"]
        )
        states.append(mde.last_state)
        gt = f["depth"]
        sub = f["region"][::stride, ::stride]
        r, z = rel[::stride, ::stride][sub].astype(np.float64), gt[::stride, ::stride][sub].astype(np.float64)
        ok = np.isfinite(r) & np.isfinite(z) & (z > 0)
        r, z = r[ok], z[ok]
        rs.append(r)
        zs.append(z)
        for fam in FAMILIES:
            per_frame[fam].append(fit_percent(r, z, fam)[0])
        ar, pred = aligned_abs_rel(rel, gt, f["region"])
        abs_rel.append(ar)
        abs_rel_all.append(aligned_abs_rel(rel, gt)[0])
        m = f["region"] & np.isfinite(gt)
        delta1.append(float(np.mean(np.maximum(pred[m] / gt[m], gt[m] / pred[m]) < 1.25)))
        if static.any():
            r_s = rel[static].astype(np.float64)
            a, b = _affine(r_s, d_static)
            errs.append((a * r_s + b) / d_static - 1.0)
            rels.append(r_s)
    r_all, z_all = np.concatenate(rs), np.concatenate(zs)
    if r_all.size > MAX_POOLED:
        keep = np.random.default_rng(0).choice(r_all.size, size=MAX_POOLED, replace=False)
        r_all, z_all = r_all[keep], z_all[keep]
    fit = {
        fam: {
            "per_frame": round(float(np.nanmean(per_frame[fam])), 2),
            "per_frame_min": round(float(np.nanmin(per_frame[fam])), 2),
            "pooled": round(fit_percent(r_all, z_all, fam)[0], 2),
        }
        for fam in FAMILIES
    }
    return {
        "fit_percent": fit,
        "abs_rel": {
            "region_mean": round(float(np.mean(abs_rel)), 4),
            "region_median": round(float(np.median(abs_rel)), 4),
            "region_max": round(float(np.max(abs_rel)), 4),
            "all_surface_mean": round(float(np.mean(abs_rel_all)), 4),
            "delta1_region_mean": round(float(np.mean(delta1)), 4),
        },
        "temporal": temporal(states, errs, rels),
    }


def temporal(states, errs: list[np.ndarray], rels: list[np.ndarray]) -> dict:
    """Flicker and jumps of the hidden affine map; stability of the static pixels' error."""
    log_s = np.log([s.scale for s in states])
    shift = np.array([s.shift for s in states])
    jumped = np.array([s.jumped for s in states])[1:]
    out = {
        "jumps": int(jumped.sum()),
        "dlog_scale_std": round(float(np.std(np.diff(log_s)[~jumped])), 4) if (~jumped).any() else None,
        "dshift_std": round(float(np.std(np.diff(shift)[~jumped])), 4) if (~jumped).any() else None,
        "log_scale_range": round(float(np.ptp(log_s)), 4),
    }
    if errs:
        after = []
        for t in range(1, len(rels)):
            a, b = _affine(rels[t], rels[0])
            after.append(float(np.std(a * rels[t] + b - rels[0]) / np.mean(rels[0])))
        corr = [float(np.corrcoef(errs[0], errs[t])[0, 1]) for t in range(1, len(errs))]
        out.update(
            {
                "static_pixels": int(errs[0].size),
                "static_error_std": round(float(np.mean([np.std(e) for e in errs])), 4),
                "static_residual_vs_frame0_std": round(float(np.mean(after)), 4) if after else None,
                "static_error_corr_vs_frame0_mean": round(float(np.mean(corr)), 4) if corr else None,
                "static_error_corr_vs_frame0_last": round(corr[-1], 4) if corr else None,
            }
        )
    return out


def _finite(obj):
    """The result with NaN/inf replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return None if isinstance(obj, float) and not math.isfinite(obj) else obj


def _parse_set(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item!r}: expected key=value")
        out[key.strip()] = int(value) if value.strip().lstrip("-").isdigit() else float(value)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", help="scenario TOML (default: the bundled one)")
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    ap.add_argument("--profile", action="append", choices=PROFILE_NAMES, help="repeatable (default: all)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a parameter of every profile run (repeatable)",
    )
    ap.add_argument("--stride", type=int, default=4, help="every N-th row and column, as fit-table")
    ap.add_argument("--static-margin-px", type=int, default=3)
    ap.add_argument("--no-reference", action="store_true", help="skip the perfect-model reference")
    args = ap.parse_args()
    scenario = default_scenario() if args.scenario is None else load_scenario(args.scenario)
    scenario = with_overrides(scenario, frames=args.frames, seed=args.seed, width=args.width, height=args.height)
    overrides = _parse_set(args.set)
    profiles = {name: resolve_profile(name, overrides) for name in (args.profile or PROFILE_NAMES)}
    sim = Simulation(scenario)
    frames = render(sim)
    static = static_pixels(frames, args.static_margin_px)
    region = np.concatenate([f["depth"][f["region"]] for f in frames])
    result = {
        "benchmark": "mde_calibration",
        "scenario": args.scenario or "default",
        "frames": len(frames),
        "seed": args.seed,
        "size": f"{sim.camera.width}x{sim.camera.height}",
        "stride": args.stride,
        "overrides": overrides,
        "region": {
            "pixel_fraction": round(float(np.mean([f["region"].mean() for f in frames])), 4),
            "depth_m_p1_p50_p99": [round(float(x), 3) for x in np.percentile(region, [1, 50, 99])],
            "static_pixels": int(static.sum()),
        },
        "profiles": {name: evaluate(p, frames, sim.mde.seed, static, args.stride) for name, p in profiles.items()},
    }
    if not args.no_reference:
        # What the scene allows: every effect off, so r = scale / Z + shift exactly. Its poly2 - linear
        # gap is the curvature of 1/Z over the region's depth band, the most any depth model shows
        # without errors that bend the fit.
        ideal = evaluate(MdeErrorParams.ideal(), frames, sim.mde.seed, static, args.stride)
        result["reference_perfect_model"] = {"fit_percent": ideal["fit_percent"], "abs_rel": ideal["abs_rel"]}
    for res in result["profiles"].values():
        fit = res["fit_percent"]
        res["checks"] = {
            "poly2_per_frame_in_92_98": 92.0 <= fit["poly2"]["per_frame"] <= 98.0,
            "poly2_minus_linear_per_frame_ge_3": fit["poly2"]["per_frame"] - fit["linear"]["per_frame"] >= 3.0,
            "abs_rel_region_in_0.02_0.06": 0.02 <= res["abs_rel"]["region_mean"] <= 0.06,
            "per_frame_order": sorted(PAPER_FIT_FAMILIES, key=lambda k: -fit[k]["per_frame"]),
        }
    print(json.dumps(_finite(result), indent=2, allow_nan=False))


if __name__ == "__main__":
    main()
