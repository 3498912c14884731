"""Closed-loop marker pick-and-place in simulation (paper sections "End Effector Control" and
"Marker pick place task", Table II); the ``kinedepth-viz pick-place`` subcommand.

Modules: ``config`` (``TaskConfig``, method names and suffixes), ``episode`` (one trial: perception,
state, goals, the phase sequence; its module docstring describes the control step), ``motion`` (hand
orientation), ``task`` (task geometry and success checks), ``schema`` (the result types); this module
draws the trial placements and runs the methods over them (``eval.parallel.map_tasks``).

Image-space final approach (``TaskConfig.final_approach``, method suffix ``+image`` / ``+table``, e.g.
``kf+image``): the descent from ``approach_height_m`` above the marker compares the FK TCP (its pixel and
camera depth, from kinematics + calibration) with a goal on the marker's pixel ray, whose depth is the
kinematic surface depth at γ^x plus the regressor's depth difference marker - γ^x (``+image``; a common
shift of f cancels), or the known marker-axis height above the table (``+table``; no depth in the descent;
``+table*`` also take the marker's yaw from its pixels cast onto the table plane, ``TaskConfig.marker_yaw``).
Image-space placing (``TaskConfig.place_approach``, suffix ``+tablecup`` / ``+imagecup``): after the grasp the
FK TCP is lifted and servoed onto the cup axis found from the cup silhouette's bottom contour on the known
table plane (``pickplace.task.cup_axis_on_table``), at the known rim height (cup model) + release height.

The oracle method replaces f(r(.), β) by the ground-truth depth at the same pixels (upper bound).
Trial placements whose marker or cup is partly hidden at the start (``placement_visible``) are
re-drawn. Methods: the estimators and the presets of ``presets.METHODS`` (e.g. kf_disparity_slow).
Phases: warm-up (static, estimator converges) -> rotate the hand to the marker's yaw (joint 7) ->
approach above the marker -> descend -> close (grasp check, marker attached on success) -> lift
-> above the cup -> open (place check). Success criteria: ``pickplace_task``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..eval.parallel import map_tasks
from ..robot.model import default_robot
from .config import DEFAULT_METHODS, EE_KEYPOINTS, METHOD_VARIANTS, PLACE_IMAGE_VARIANTS, TaskConfig, pick_method_names
from .episode import Episode
from .schema import PickPlaceMethod, PickPlaceResult, TrialResult
from .task import CONFIGS, Placement, placed_scenario, sample_placement

__all__ = [
    "DEFAULT_METHODS",
    "EE_KEYPOINTS",
    "METHOD_VARIANTS",
    "PLACE_IMAGE_VARIANTS",
    "TaskConfig",
    "placement_visible",
    "run_pick_place",
    "run_trial",
    "trial_placements",
]


def run_trial(
    method: str, placement: Placement, mde_seed: int, cfg: TaskConfig = TaskConfig(), *, trial: int = 0
) -> TrialResult:
    """One closed-loop pick-and-place trial (``trial``: its index in the run)."""
    t0 = time.perf_counter()
    res = Episode(method, placement, mde_seed, cfg).run()
    return TrialResult.from_json(
        {**res, "wall_s": round(time.perf_counter() - t0, 2), "trial": trial, "config": placement.config}
    )


def placement_visible(placement: Placement, *, min_frac: float = 0.9) -> bool:
    """Whether marker and cup are in clear view of the camera with the robot at home.

    Points inside the objects are projected: 11 on the marker's axis (over 90 % of its length) and
    24 + 12 inside the cup's wall (mid-wall radius) at the rim and, on the camera-facing half, at
    mid-height. The ray to a point inside a solid hits that solid first unless something is in
    front, so a point counts as seen where the rendered segmentation at its pixel is its own object. Both need ``min_frac`` seen: a
    marker half behind the glass or the arm gives a goal pixel that is not the marker's centre
    (trial 24 of seed 0 was "not_detected": its centroid pixel showed the glass in front of it).
    """
    from ..sim.render import Renderer
    from ..sim.scenario import default_scenario
    from ..sim.scene import SimScene

    sc = placed_scenario(default_scenario(), placement)
    robot = default_robot(sc.robot.mesh_kind)
    scene = SimScene(sc, robot)
    out = Renderer(scene).render(robot.home_q)
    cam = scene.camera
    marker, cup = sc.object("marker"), sc.object("cup")
    T = marker.T_base_object()
    t = np.linspace(-0.45, 0.45, 11) * marker.size[1]
    pts_m = T[:3, 3] + t[:, None] * T[:3, 2]
    c = np.asarray(cup.position, float)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1) * (cup.size[0] - 0.5 * cup.size[2])
    front = ring[:, :2] @ (cam.position_base[:2] - c[:2]) > 0
    pts_c = np.concatenate([c + ring + [0.0, 0.0, 0.5 * cup.size[1] - 0.001], (c + ring)[front]])

    def seen(pts: np.ndarray, seg_id: int) -> float:
        uv, z = cam.project(pts)
        ok = cam.in_image(uv) & (z > 0)
        hit = np.zeros(len(pts), bool)
        ij = np.round(uv[ok]).astype(int)
        hit[ok] = out.seg[ij[:, 1], ij[:, 0]] == seg_id
        return float(hit.mean())

    return (
        seen(pts_m, scene.object_seg_ids["marker"]) >= min_frac and seen(pts_c, scene.object_seg_ids["cup"]) >= min_frac
    )


_MAX_DRAWS = 50
"""Placement draws per trial before a run gives up (seed 0 needed at most 2)."""


def trial_placements(trials: int, seed: int, *, check_visible: bool = True) -> list[tuple[Placement, int]]:
    """The placements (configs cycling easy, intermediate, hard) and MDE seeds of a run.

    Trial k draws from ``SeedSequence([seed, k])``; a placement failing ``placement_visible`` is
    re-drawn from ``SeedSequence([seed, k, attempt])`` (attempt 1, 2, ...), so visible placements
    are the same as without the check.
    """
    from ..sim.scenario import default_scenario

    sc = default_scenario()
    out = []
    for k in range(trials):
        for attempt in range(_MAX_DRAWS):
            ss = np.random.SeedSequence([seed, k] if attempt == 0 else [seed, k, attempt])
            place_ss, mde_ss = ss.spawn(2)
            placement = sample_placement(sc, CONFIGS[k % 3], np.random.default_rng(place_ss))
            if not check_visible or placement_visible(placement):
                break
        else:
            raise ValueError(
                f"trial {k} ({CONFIGS[k % 3]}): no placement with marker and cup in the camera's view in "
                f"{_MAX_DRAWS} draws: check the scenario's camera and table"
            )
        out.append((placement, int(mde_ss.generate_state(1)[0])))
    return out


def _trial_task(args: tuple[str, int, Placement, int, TaskConfig]) -> TrialResult:
    method, k, placement, mde_seed, cfg = args
    return run_trial(method, placement, mde_seed, cfg, trial=k)


def _rate(x: list[bool]) -> float:
    return round(float(np.mean(x)), 4)


def _method_row(per: list[TrialResult]) -> PickPlaceMethod:
    """The Table II row of one method's trials."""
    by = {}
    for c in CONFIGS:
        sel = [r.success for r in per if r.config == c]
        by[c] = _rate(sel) if sel else None
    lat = [abs(r.grasp_error_mm[1]) for r in per if r.grasp_error_mm]
    rel_err = [r.release_error_mm for r in per if r.release_error_mm is not None]
    grasped = [r.place for r in per if r.grasp]
    return PickPlaceMethod(
        success_rate=_rate([r.success for r in per]),
        by_config=by,
        trials=len(per),
        grasp_rate=_rate([r.grasp for r in per]),
        place_rate_given_grasp=_rate(grasped) if grasped else None,
        median_grasp_lateral_error_mm=round(float(np.median(lat)), 2) if lat else None,
        median_release_error_mm=round(float(np.median(rel_err)), 2) if rel_err else None,
        per_trial=tuple(per),
    )


def run_pick_place(
    *,
    trials: int = 25,
    seed: int = 0,
    methods: Sequence[str] = DEFAULT_METHODS,
    workers: int = 1,
    executor: Any = None,
    progress: bool = True,
    mde_profile: str | None = None,
    mde_overrides: Mapping[str, float] | None = None,
) -> PickPlaceResult:
    """Run every method on the same ``trials`` placements (``kinedepth-viz pick-place``).

    Deterministic for a seed (each trial's randomness comes from ``SeedSequence([seed, k])``,
    independent of the worker it runs on; ``eval.parallel.map_tasks`` runs the trials on ``executor``:
    process, dask or a scheduler address, ``eval.parallel.Executor``). ``mde_profile`` / ``mde_overrides``:
    the simulated depth model's profile and numbers (``TaskConfig.mde_profile``; checked before any trial).
    """
    from ..eval.mde_variants import mde_params
    from ..presets import check_method
    from ..sim.scenario import default_scenario

    valid = pick_method_names()
    methods = [check_method(m, valid, variants=tuple(METHOD_VARIANTS)) for m in dict.fromkeys(methods)]
    if trials < 1 or workers < 1:
        raise ValueError("trials and workers must be >= 1")
    cfg = TaskConfig(mde_profile=mde_profile, mde_overrides=tuple(sorted((mde_overrides or {}).items())))
    mde_params(
        default_scenario().mde, cfg.mde_profile, dict(cfg.mde_overrides)
    )  # a bad key fails here, not in a worker
    t0 = time.perf_counter()
    plan = trial_placements(trials, seed)
    jobs = [(m, k, p, s, cfg) for m in methods for k, (p, s) in enumerate(plan)]
    done = map_tasks(
        _trial_task, jobs, workers=workers, executor=executor, desc="pick-place", unit="trial", progress=progress
    )
    rows = {m: _method_row(done[i * trials : (i + 1) * trials]) for i, m in enumerate(methods)}
    return PickPlaceResult(
        rows, trials, seed, tuple(p for p, _ in plan), cfg, round(time.perf_counter() - t0, 1), workers=workers
    )
