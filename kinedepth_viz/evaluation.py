"""Metrics of metric depth against ground truth, and the paper's evaluations on a recording.

Where it sits: after ``pipeline.metric_depth`` (DESIGN.md, "Data flow"), for sources that carry a
ground-truth depth image. Two metrics follow the paper's Table "traj_comparison":

- **keypoint error** (per keypoint γ^i): |Ẑ(γ^i) - Z_gt(γ^i)|, both read at the keypoint pixel of
  the depth images ("using the depth image as ground truth at the pixel coordinates γ^i"). Both are
  read at the *nearest* pixel: bilinear interpolation across the silhouette of the arm would mix
  arm and background into a depth that exists nowhere. Keypoints that are not visible (outside the
  image or self-occluded per the Observation) are skipped, since there the GT pixel shows another
  surface than the keypoint.
- **overall scene error**: mean |Ẑ - Z_gt| over the **task-space region**: the pixels whose GT depth
  back-projects (``PinholeCamera.backproject``) to a base-frame point inside an axis-aligned box
  (``TaskRegion``). The default box is the default simulated table (x in [-0.3, 1.0] m, y in
  [-0.6, 0.6] m, from 1 cm below its top z = 0 up to z = 1.2 m, above the Panda's reach), so it
  holds the robot, the table top and the objects on it and excludes floor, walls and sky.
  Pixels where the prediction is not finite count as missing (reported as ``coverage``), not as
  zero error.

Oracles see the GT of the frame they are scored on (upper bounds, not methods): the least-squares
2nd-order polynomial of metric depth in r on the region (``oracle_poly2``), and the least-squares
scale and shift in disparity 1/Z = a r + b (``oracle_affine``, the MiDaS alignment).

``evaluate_recording`` runs estimators and oracles over a recording in one pass (the CLI's
``eval``); ``fit_table`` reproduces the paper's curve-fit table (the CLI's ``fit-table``).
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .camera import PinholeCamera
from .regressors import get_regressor

__all__ = [
    "DEFAULT_METHODS",
    "ORACLES",
    "PAPER_FIT_FAMILIES",
    "TaskRegion",
    "evaluate_recording",
    "fit_percent",
    "fit_table",
    "keypoint_abs_errors",
    "oracle_beta",
    "oracle_depth",
    "r_squared",
    "sample_nearest",
    "scene_abs_error",
    "write_json",
]

PAPER_FIT_FAMILIES: tuple[str, ...] = ("gaussian", "log", "power", "rational", "linear", "poly2")
"""The six regressor families of the paper's curve-fit table, in its row order."""


@dataclasses.dataclass(frozen=True)
class TaskRegion:
    """An axis-aligned box in the robot base frame: the task space of the scene error."""

    lower_base: tuple[float, float, float] = (-0.3, -0.6, -0.01)
    """(3,) minimum corner [x, y, z] in metres (base frame)."""
    upper_base: tuple[float, float, float] = (1.0, 0.6, 1.2)
    """(3,) maximum corner [x, y, z] in metres (base frame)."""

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower_base, dtype=np.float64)
        hi = np.asarray(self.upper_base, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
            raise ValueError(f"region corners must be 3 finite numbers, got {self.lower_base}, {self.upper_base}")
        if not np.all(hi > lo):
            raise ValueError(f"region upper corner {self.upper_base} must exceed lower corner {self.lower_base}")
        object.__setattr__(self, "lower_base", tuple(float(x) for x in lo))
        object.__setattr__(self, "upper_base", tuple(float(x) for x in hi))

    def contains(self, p_base: npt.ArrayLike) -> np.ndarray:
        """(N,) bool: points (N, 3) inside the closed box (NaN points are outside)."""
        p = np.asarray(p_base, dtype=np.float64).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            return np.all((p >= self.lower_base) & (p <= self.upper_base), axis=1)

    def mask(self, camera: PinholeCamera, depth_gt_m: npt.ArrayLike) -> np.ndarray:
        """(H, W) bool: pixels with finite positive GT depth whose 3D point lies in the box."""
        gt = np.asarray(depth_gt_m, dtype=np.float64)
        if gt.shape != (camera.height, camera.width):
            raise ValueError(f"GT depth shape {gt.shape} != camera size {(camera.height, camera.width)}")
        ok = np.isfinite(gt) & (gt > 0)
        out = np.zeros(gt.shape, dtype=bool)
        rows, cols = np.nonzero(ok)
        uv = np.stack([cols, rows], axis=1).astype(np.float64)
        out[rows, cols] = self.contains(camera.backproject(uv, gt[rows, cols]))
        return out


# ------------------------------------------------------------------------------- metrics
def sample_nearest(img: npt.ArrayLike, uv_px: npt.ArrayLike) -> np.ndarray:
    """Values of an (H, W) image at the pixels nearest to (M, 2) ``uv_px``; NaN outside the image.

    Pixel (0, 0) is the centre of the top-left pixel, so the nearest pixel is ``round(u), round(v)``.
    """
    a = np.asarray(img, dtype=np.float64)
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    out = np.full(uv.shape[0], np.nan)
    with np.errstate(invalid="ignore"):
        col = np.floor(uv[:, 0] + 0.5)
        row = np.floor(uv[:, 1] + 0.5)
        ok = np.isfinite(uv).all(axis=1) & (col >= 0) & (col < a.shape[1]) & (row >= 0) & (row < a.shape[0])
    out[ok] = a[row[ok].astype(np.int64), col[ok].astype(np.int64)]
    return out


def keypoint_abs_errors(
    depth_pred_m: npt.ArrayLike,
    depth_gt_m: npt.ArrayLike,
    uv_px: npt.ArrayLike,
    visible: npt.ArrayLike | None = None,
) -> np.ndarray:
    """(M,) |Ẑ(γ^i) - Z_gt(γ^i)| at the nearest pixel of each keypoint (paper Table traj_comparison).

    Args:
        depth_pred_m: (H, W) predicted metric depth.
        depth_gt_m: (H, W) ground-truth metric depth (inf/NaN where nothing).
        uv_px: (M, 2) keypoint pixels γ^i.
        visible: optional (M,) bool; invisible keypoints give NaN.

    Returns:
        (M,) float64 absolute errors in metres; NaN where invisible, outside the image, or either
        depth is not finite.
    """
    pred = np.asarray(depth_pred_m)
    gt = np.asarray(depth_gt_m)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise ValueError(f"prediction {pred.shape} and GT {gt.shape} must be the same (H, W)")
    with np.errstate(invalid="ignore"):  # inf - inf where both images show nothing
        err = np.abs(sample_nearest(pred, uv_px) - sample_nearest(gt, uv_px))
    if visible is not None:
        vis = np.asarray(visible, dtype=bool).reshape(-1)
        if vis.shape != err.shape:
            raise ValueError(f"visible has shape {vis.shape}, expected {err.shape}")
        err[~vis] = np.nan
    err[~np.isfinite(err)] = np.nan
    return err


def scene_abs_error(
    depth_pred_m: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike
) -> tuple[float, float]:
    """Mean absolute depth error over a region, and the fraction of it the prediction covers.

    Args:
        depth_pred_m: (H, W) predicted metric depth (non-finite = no prediction).
        depth_gt_m: (H, W) ground truth.
        mask: (H, W) bool region (e.g. ``TaskRegion.mask``); pixels with non-finite GT are dropped.

    Returns:
        (mae_m, coverage): mean |Ẑ - Z_gt| over region pixels with a finite prediction (NaN if
        none), and that pixel count divided by the region's.
    """
    pred = np.asarray(depth_pred_m, dtype=np.float64)
    gt = np.asarray(depth_gt_m, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    if not (pred.shape == gt.shape == m.shape):
        raise ValueError(f"shapes differ: prediction {pred.shape}, GT {gt.shape}, mask {m.shape}")
    region = m & np.isfinite(gt)
    n = int(region.sum())
    if n == 0:
        return float("nan"), 0.0
    used = region & np.isfinite(pred)
    if not used.any():
        return float("nan"), 0.0
    return float(np.mean(np.abs(pred[used] - gt[used]))), float(used.sum() / n)


def r_squared(pred: npt.ArrayLike, truth: npt.ArrayLike) -> float:
    """Coefficient of determination 1 - SS_res / SS_tot over the finite pairs (NaN if < 2)."""
    p = np.asarray(pred, dtype=np.float64).ravel()
    t = np.asarray(truth, dtype=np.float64).ravel()
    ok = np.isfinite(p) & np.isfinite(t)
    if ok.sum() < 2:
        return float("nan")
    p, t = p[ok], t[ok]
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    if ss_tot == 0.0:
        return float("nan")
    return 1.0 - float(np.sum((t - p) ** 2)) / ss_tot


# ------------------------------------------------------------------------------- oracles
ORACLES: dict[str, str] = {"oracle_poly2": "poly2", "oracle_affine": "inverse_affine"}
"""Oracle method name -> regressor family fitted to the frame's own GT on the region."""


def _region_samples(depth_rel: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    rel = np.asarray(depth_rel, dtype=np.float64)
    gt = np.asarray(depth_gt_m, dtype=np.float64)
    m = np.asarray(mask, dtype=bool) & np.isfinite(rel) & np.isfinite(gt) & (gt > 0)
    return rel[m], gt[m]


def oracle_beta(depth_rel: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike, family: str = "poly2") -> np.ndarray:
    """β of ``family`` fitted by least squares to (r, Z_gt) of the region's pixels.

    poly2: least squares in depth (the best 2nd-order polynomial in the L2 sense); inverse_affine:
    least squares in disparity 1/Z = a r + b (``InverseAffineRegressor.fit``).
    """
    r, z = _region_samples(depth_rel, depth_gt_m, mask)
    return get_regressor(family).fit(r, z)


def oracle_depth(
    depth_rel: npt.ArrayLike, depth_gt_m: npt.ArrayLike, mask: npt.ArrayLike, family: str = "poly2"
) -> tuple[np.ndarray, np.ndarray]:
    """The oracle's metric depth map (H, W) (β applied to every pixel) and its β."""
    beta = oracle_beta(depth_rel, depth_gt_m, mask, family)
    return get_regressor(family).apply(np.asarray(depth_rel, dtype=np.float64), beta), beta


def fit_percent(rel: npt.ArrayLike, depth_m: npt.ArrayLike, family: str) -> tuple[float, np.ndarray]:
    """Fit percentage of the paper's curve-fit table: 100 R² of Z = f(r, β̂), β̂ least squares.

    Returns:
        (percent, beta). NaN percent if the fit fails (e.g. too few samples, no convergence).
    """
    reg = get_regressor(family)
    r = np.asarray(rel, dtype=np.float64).ravel()
    z = np.asarray(depth_m, dtype=np.float64).ravel()
    try:
        beta = reg.fit(r, z)
    except (ValueError, RuntimeError, np.linalg.LinAlgError):
        return float("nan"), np.full(reg.num_params, np.nan)
    with np.errstate(all="ignore"):
        pred = reg.apply(r, beta)
    return 100.0 * r_squared(pred, z), beta


# ------------------------------------------------------------------------------- recordings
DEFAULT_METHODS: tuple[str, ...] = ("kf", "lstm", "hybrid", "lsq", "affine")
"""Estimators ``evaluate_recording`` runs when none are named (the oracles are added to them)."""


def _json_float(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def _open_for_eval(data: str | Path, *, need_gt: bool = True, source: Any | None = None):  # -> (Recording, robot, spec)
    from .recording import Recording
    from .robot import RobotModel, load_keypoint_spec

    rec = Recording.open(data) if source is None else source
    if not rec.meta.has_rel:
        raise ValueError(f"{data}: recording has no relative depth (needed to evaluate)")
    if need_gt and not rec.meta.has_gt:
        raise ValueError(f"{data}: recording has no ground-truth depth (needed to evaluate)")
    robot = RobotModel.load(None if rec.meta.robot in ("", "panda") else rec.meta.robot)
    # The spec travels inside the recording as TOML text; the loader reads files.
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "keypoints.toml"
        spec_path.write_text(rec.meta.keypoints_toml)
        spec = load_keypoint_spec(spec_path, link_names=robot.link_names)
    return rec, robot, spec


def _frame_range(n: int, skip_frames: int, max_frames: int | None) -> range:
    if skip_frames < 0 or (max_frames is not None and max_frames <= 0):
        raise ValueError(f"skip_frames must be >= 0 and max_frames > 0, got {skip_frames}, {max_frames}")
    stop = n if max_frames is None else min(n, max_frames)
    return range(0, stop)


def evaluate_recording(
    data: str | Path,
    methods: Sequence[str] = DEFAULT_METHODS,
    *,
    oracles: bool = True,
    region: TaskRegion | None = None,
    max_frames: int | None = None,
    skip_frames: int = 0,
    progress: bool = False,
    source: Any | None = None,
) -> dict[str, Any]:
    """Keypoint and scene errors of each method over a recording (paper Table traj_comparison).

    Every estimator starts from ``reset()`` at frame 0 and steps through the frames in order; all
    methods share one pass over the frames. Frames before ``skip_frames`` are stepped but not
    scored (the warm-up of the online estimators).

    Args:
        data: recording folder (needs relative and GT depth).
        methods: estimator names for ``estimators.make_estimator`` (paper defaults) or presets of
            ``benchmark.METHODS`` (e.g. "kf_disparity_slow", "kf_disparity_surface").
        oracles: also score ``oracle_poly2`` and ``oracle_affine`` (see module docstring).
        region: task-space box of the scene error (default ``TaskRegion()``).
        max_frames: use only the first ``max_frames`` frames.
        skip_frames: unscored leading frames.
        progress: show a tqdm bar on stderr.
        source: frames to use instead of ``Recording.open(data)`` (same ``len``/``[i]``/``meta``),
            e.g. ``live.RelativeDepthSource`` adding model relative depth; ``data`` is then only a label.

    Returns:
        JSON-ready dict ``{"frames", "scored_frames", "keypoint_names", "region", "methods": {name:
        {"keypoint_error_m": [M], "keypoint_error_std_m": [M], "keypoint_frames": [M],
        "scene_error_m", "scene_error_std_m", "scene_coverage", "final_beta", "ms_per_frame"}}}``
        with means (std) over the scored frames; null where a keypoint was never visible.
    """
    from tqdm import tqdm

    from .benchmark import make_method
    from .keypoints import KeypointProjector, RobotSurfaceSampler
    from .pipeline import metric_depth

    region = TaskRegion() if region is None else region
    methods = list(dict.fromkeys(methods))
    for m in methods:
        if m in ORACLES:
            raise ValueError(f"{m!r} is an oracle; it is included unless oracles=False")
    made = {m: make_method(m) for m in methods}  # ValueError names an unknown method
    estimators = {m: est for m, (est, _) in made.items()}
    surface_methods = {m for m, (_, source) in made.items() if source == "surface"}
    rec, robot, spec = _open_for_eval(data, source=source)
    projector = KeypointProjector(robot, spec)
    sampler = RobotSurfaceSampler(robot, rng=0) if surface_methods else None
    names = methods + (list(ORACLES) if oracles else [])
    kp_err: dict[str, list[np.ndarray]] = {m: [] for m in names}
    scene: dict[str, list[float]] = {m: [] for m in names}
    cover: dict[str, list[float]] = {m: [] for m in names}
    seconds = {m: 0.0 for m in names}
    final_beta: dict[str, list[float]] = {}
    for est in estimators.values():
        est.reset()
    frames = _frame_range(len(rec), skip_frames, max_frames)
    for i in tqdm(frames, desc="eval", unit="frame", disable=not progress):
        frame = rec[i]
        obs = projector.observe(frame.q, frame.camera, frame.depth_rel)
        surf = sampler.observe(frame.q, frame.camera, frame.depth_rel) if sampler is not None else None
        scored = i >= skip_frames
        mask = region.mask(frame.camera, frame.depth_gt_m) if scored else None
        preds: dict[str, np.ndarray] = {}
        for m, est in estimators.items():
            t0 = time.perf_counter()
            estimate = est.step(surf if m in surface_methods else obs)
            depth_m, _ = metric_depth(frame.depth_rel, estimate)
            seconds[m] += time.perf_counter() - t0
            preds[m] = depth_m
            final_beta[m] = [float(b) for b in estimate.mean]
        if not scored:
            continue
        if oracles:
            for m, family in ORACLES.items():
                t0 = time.perf_counter()
                try:
                    preds[m], beta = oracle_depth(frame.depth_rel, frame.depth_gt_m, mask, family)
                    final_beta[m] = [float(b) for b in beta]
                except ValueError:  # an empty region: nothing to fit
                    preds[m] = np.full(frame.depth_rel.shape, np.nan)
                seconds[m] += time.perf_counter() - t0
        for m in names:
            kp_err[m].append(keypoint_abs_errors(preds[m], frame.depth_gt_m, obs.uv_px, obs.visible))
            mae, cov = scene_abs_error(preds[m], frame.depth_gt_m, mask)
            scene[m].append(mae)
            cover[m].append(cov)
    n_scored = max(0, len(frames) - skip_frames)
    out_methods: dict[str, Any] = {}
    for m in names:
        errs = np.array(kp_err[m]).reshape(-1, len(spec))
        s = np.array(scene[m], dtype=np.float64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns -> NaN, reported as null
            kp_mean, kp_std = np.nanmean(errs, axis=0), np.nanstd(errs, axis=0)
            out_methods[m] = {
                "keypoint_error_m": [_json_float(x) for x in kp_mean],
                "keypoint_error_std_m": [_json_float(x) for x in kp_std],
                "keypoint_frames": [int(x) for x in np.isfinite(errs).sum(axis=0)],
                "scene_error_m": _json_float(float(np.nanmean(s))) if s.size else None,
                "scene_error_std_m": _json_float(float(np.nanstd(s))) if s.size else None,
                "scene_coverage": _json_float(float(np.mean(cover[m]))) if cover[m] else None,
                "final_beta": final_beta.get(m),
                "ms_per_frame": 1000.0 * seconds[m] / max(1, len(frames) if m in estimators else n_scored),
            }
    return {
        "data": str(data),
        "frames": len(frames),
        "scored_frames": n_scored,
        "keypoint_names": [k.name for k in spec],
        "region": {"lower_base": list(region.lower_base), "upper_base": list(region.upper_base)},
        "methods": out_methods,
    }


def fit_table(
    data: str | Path,
    families: Sequence[str] = PAPER_FIT_FAMILIES + ("inverse_affine",),
    *,
    region: TaskRegion | None = None,
    stride: int = 4,
    max_samples: int = 200_000,
    max_frames: int | None = None,
    seed: int = 0,
    progress: bool = False,
    source: Any | None = None,
) -> dict[str, Any]:
    """The paper's curve-fit table: fit% = 100 R² of Z_gt predicted from r by each family.

    Samples are the region's pixels (``TaskRegion``) of every ``stride``-th row and column.
    ``fit_percent`` pools all frames into one fit, as the paper fits "data collected from our
    experiments" (a random subset of ``max_samples`` if more, drawn with ``seed``);
    ``fit_percent_per_frame`` is the mean over frames of a fit to each frame alone, which is what
    an online estimator faces, since the depth model's scale and shift change between frames.

    ``source``: a frame source used instead of opening ``data`` (e.g. ``live.RelativeDepthSource``
    with an ONNX model's relative depth).

    Returns:
        JSON-ready ``{"frames", "samples", "families": {name: {"fit_percent",
        "fit_percent_per_frame", "beta", "in_paper"}}}``.
    """
    from tqdm import tqdm

    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    for f in families:
        get_regressor(f)  # ValueError names an unknown family before any work
    region = TaskRegion() if region is None else region
    rec, _, _ = _open_for_eval(data, source=source)
    rels, gts = [], []
    per_frame: dict[str, list[float]] = {f: [] for f in families}
    frames = _frame_range(len(rec), 0, max_frames)
    for i in tqdm(frames, desc="fit-table", unit="frame", disable=not progress):
        frame = rec[i]
        mask = region.mask(frame.camera, frame.depth_gt_m)
        r, z = _region_samples(frame.depth_rel[::stride, ::stride], frame.depth_gt_m[::stride, ::stride], mask[::stride, ::stride])
        rels.append(r)
        gts.append(z)
        for f in families:
            per_frame[f].append(fit_percent(r, z, f)[0])
    r_all, z_all = np.concatenate(rels), np.concatenate(gts)
    if r_all.size > max_samples:
        keep = np.random.default_rng(seed).choice(r_all.size, size=max_samples, replace=False)
        r_all, z_all = r_all[keep], z_all[keep]
    table: dict[str, Any] = {}
    for f in families:
        pct, beta = fit_percent(r_all, z_all, f)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            pf = float(np.nanmean(per_frame[f])) if per_frame[f] else float("nan")
        table[f] = {
            "fit_percent": _json_float(pct),
            "fit_percent_per_frame": _json_float(pf),
            "beta": [_json_float(b) for b in beta],
            "in_paper": f in PAPER_FIT_FAMILIES,
        }
    return {"data": str(data), "frames": len(frames), "samples": int(r_all.size), "stride": stride, "families": table}


def write_json(obj: dict[str, Any], path: str | Path) -> None:
    """Write a result dict as JSON (strict: no NaN; parent folders created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")
