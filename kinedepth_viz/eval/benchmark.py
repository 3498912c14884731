"""Multi-trajectory benchmark: the paper's Table I (keypoint and scene error) as mean ± std over seeds.

Where it sits: on top of ``scoring`` (the per-frame loop shared with the recording evaluation),
``metrics`` and ``sim.generate.Simulation`` (frames rendered in memory, never written).
``run_benchmark`` simulates the default scenario with seeds S..S+N-1, steps every method through each
trajectory and scores every frame: per-keypoint error |Ẑ(γ^i) - Z_gt(γ^i)| and scene error over
``TaskRegion``; a trajectory's number is the mean over its frames, the table's the mean ± std over
trajectories, returned as a ``schema.BenchmarkResult``. Beside that mean, each method's ``breakdown``
(``summary.method_breakdown``): the median over trajectories, the median and 90th percentile of the
per-frame errors, the scene error in parts (robot, table, objects, room; inside / outside the
keypoints' depth span; the workspace box, ``parts``) and the NIS/n of the Kalman-type estimators.
``report.write_report`` turns the result into markdown and PNG figures (the CLI's ``benchmark``).

Methods are the named presets of ``presets.METHODS``. Errors are always scored at the M keypoints of
``KeypointProjector``, whatever a method observes.

Parallelism: one trajectory per task on ``parallel.map_tasks`` (a ``spawn`` pool or Dask, one torch thread
per task). A trajectory's result depends only on its seed, so the output is the same for any ``workers``
and executor.

Random streams of trajectory ``seed``: ``[seed, 1]`` the robot-surface sampler, ``[seed, 2]`` the
correlation figure's pixel subset, ``[seed, 3]`` the support-plane sampler (``STREAMS``).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from ..core.anchoring import AnchorTrack
from ..presets import ORACLES, MethodSpec, check_methods, default_methods, make_method, method_spec, needs_anchor
from ..robot.model import default_robot
from .mde_variants import mde_params, scenario_with_mde
from .metrics import TaskRegion
from .parallel import Executor, map_tasks
from .parts import WORKSPACE, seg_parts
from .schema import BenchmarkConfig, BenchmarkMethod, BenchmarkResult, Machine, Traces
from .schema_figures import Correlation, Curve
from .schema_scores import finite_or_none
from .scoring import FrameSnapshot, Scores, score_frames
from .summary import method_breakdown

__all__ = ["STREAMS", "TrajectoryScores", "run_benchmark", "run_trajectory"]

STREAMS: dict[str, int] = {"surface": 1, "correlation": 2, "plane": 3}
"""Random stream -> its id: trajectory ``seed`` draws it from ``np.random.default_rng([seed, id])``."""


@dataclasses.dataclass(frozen=True)
class TrajectoryScores:
    """One simulated trajectory scored: what ``run_trajectory`` returns and ``run_benchmark`` aggregates."""

    seed: int
    """The trajectory's seed."""
    keypoint_names: tuple[str, ...]
    """The M keypoints scored."""
    scores: Scores
    """Per-frame scores of every method and oracle (every frame scored; no snapshot)."""
    correlation: Correlation | None
    """The correlation figure's samples of frame ``correlation_frame``."""
    anchoring: AnchorTrack | None = None
    """With an ``anchored`` method: every frame's anchoring (``core.anchoring.AnchorTrack``); else None."""


def run_trajectory(
    seed: int,
    methods: Sequence[str],
    *,
    frames: int = 90,
    width: int = 320,
    height: int = 240,
    surface_samples: int = 256,
    region: TaskRegion | None = None,
    correlation_frame: int | None = None,
    correlation_samples: int = 3000,
    mde_profile: str | None = None,
    mde_overrides: Mapping[str, float] | None = None,
    events: Sequence[str] = (),
    extra_methods: Mapping[str, MethodSpec] | None = None,
) -> TrajectoryScores:
    """Simulate the default scenario with ``seed`` and score every method and oracle on each frame.

    ``correlation_frame`` (default: the middle frame) is the frame of the correlation sample, of at
    most ``correlation_samples`` task-region pixels. ``mde_profile`` / ``mde_overrides`` replace the
    depth model (``mde_variants.scenario_with_mde``); the rendered frames stay the same. ``events``
    names scene events of ``sim.events.EVENTS`` (a camera bump, a moved object, a passing person),
    placed in the run after those overrides, in order; none: the plain default scenario.
    ``extra_methods``: further named presets ``methods`` may name (a ``--config`` file's method).

    Raises:
        ValueError: an unknown method or event name (``unknown event 'x'; valid: ...``).
    """
    from ..observe.sources import ObservationSources, SupportPlane
    from ..sim.events import apply_events, check_events
    from ..sim.generate import Simulation
    from ..sim.scenario import default_scenario, with_overrides

    methods = check_methods(methods, extra_methods)
    events = check_events(events)
    region = TaskRegion() if region is None else region
    scenario = with_overrides(default_scenario(), frames=frames, seed=seed, width=width, height=height)
    scenario = scenario_with_mde(scenario, mde_profile, mde_overrides)
    scenario = apply_events(scenario, events)
    sim = Simulation(scenario, robot=default_robot(scenario.robot.mesh_kind))
    spec = sim.keypoint_spec
    observer = ObservationSources(
        sim.robot,
        spec,
        {method_spec(m, extra_methods).observation for m in methods},
        plane=SupportPlane.from_table(sim.scenario.table),
        surface_rng=np.random.default_rng([seed, STREAMS["surface"]]),
        plane_rng=np.random.default_rng([seed, STREAMS["plane"]]),
        surface_samples=surface_samples,
        anchor=needs_anchor(methods, extra_methods),
    )
    estimators = {m: make_method(m, extra_methods) for m in methods}
    T = len(sim)
    corr_frame = T // 2 if correlation_frame is None else min(correlation_frame, T - 1)
    parts = seg_parts(sim.scene.seg_labels, sim.robot.link_names)
    scores = score_frames(
        sim,
        observer,
        estimators,
        num_keypoints=len(spec),
        oracles=ORACLES,
        region=region,
        snapshot_at=corr_frame,
        seg_parts=parts,
        workspace=WORKSPACE,
    )
    corr = None if scores.snapshot is None else _correlation_sample(scores.snapshot, correlation_samples, seed)
    # the snapshot holds a whole frame: not worth sending back from a worker once sampled
    anchoring = None
    if observer.anchor is not None:
        anchoring = AnchorTrack.from_fits(observer.anchor_fits)
    return TrajectoryScores(
        int(seed), tuple(k.name for k in spec), dataclasses.replace(scores, snapshot=None), corr, anchoring
    )


def _correlation_sample(snap: FrameSnapshot, n: int, seed: int) -> Correlation:
    """(r, Z_gt) of a random subset of the region's pixels, the observations and every β of one frame."""
    frame, mask = snap.frame, snap.mask
    rel = frame.depth_rel[mask].astype(np.float64)
    gt = frame.depth_gt_m[mask].astype(np.float64)
    if rel.size > n:
        keep = np.random.default_rng([seed, STREAMS["correlation"]]).choice(rel.size, size=n, replace=False)
        rel, gt = rel[keep], gt[keep]
    obs, surf = snap.sources["keypoints"], snap.sources.get("surface")
    v = obs.valid
    surface: tuple[list[float], list[float]] = ([], [])
    if surf is not None:
        surface = surf.rel[surf.valid].tolist(), surf.depth_m[surf.valid].tolist()
    return Correlation(
        int(frame.index),
        tuple(rel.tolist()),
        tuple(gt.tolist()),
        tuple(obs.rel[v].tolist()),
        tuple(obs.depth_m[v].tolist()),
        tuple(surface[0]),
        tuple(surface[1]),
        {m: Curve(f, tuple(b)) for m, (f, b) in snap.betas.items()},
    )


def _trajectory_task(args: tuple[int, tuple[str, ...], dict]) -> TrajectoryScores:
    seed, methods, kw = args
    return run_trajectory(seed, methods, **kw)


def _mean_std(x: np.ndarray) -> tuple[float | None, float | None]:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None, None
    return float(x.mean()), float(x.std())


def run_benchmark(
    methods: Sequence[str] | None = None,
    *,
    trajectories: int = 25,
    seed: int = 0,
    frames: int = 90,
    width: int = 320,
    height: int = 240,
    surface_samples: int = 256,
    workers: int = 1,
    executor: str | Executor | None = None,
    region: TaskRegion | None = None,
    progress: bool = False,
    mde_profile: str | None = None,
    mde_overrides: Mapping[str, float] | None = None,
    events: Sequence[str] = (),
    extra_methods: Mapping[str, MethodSpec] | None = None,
) -> BenchmarkResult:
    """Every method and both oracles on ``trajectories`` simulated trajectories (seeds seed, seed+1, ...).

    ``mde_profile`` (a name of ``sim.mde_profiles.PROFILES``; None: the default scenario's) and
    ``mde_overrides`` (``MdeErrorParams`` field -> value) replace the simulated depth model; ``events``
    (names of ``sim.events.EVENTS``) puts scene events in every trajectory (``run_trajectory``);
    ``extra_methods`` names further presets (``--config``); all are
    recorded in the result's config. ``executor`` (``parallel.Executor``: process, dask or a scheduler
    address) runs the trajectories; the result does not depend on it. A bad name, key or value raises ``MdeParamError`` (the depth
    model) or ``ValueError`` (an event) before any work.

    Returns:
        ``BenchmarkResult``: per method the mean ± std across trajectories of each trajectory's mean
        over frames, the per-frame traces of the figures and the correlation sample.
    """
    methods = check_methods(default_methods() if methods is None else methods, extra_methods)
    if trajectories < 1 or frames < 1 or workers < 1 or seed < 0:
        raise ValueError(
            f"need trajectories, frames, workers >= 1 and seed >= 0; got {trajectories}, {frames}, {workers}, {seed}"
        )
    from ..sim.events import check_events
    from ..sim.mde_sim import MdeErrorParams
    from ..sim.scenario import default_scenario, with_overrides

    overrides = {k: float(v) for k, v in (mde_overrides or {}).items()}
    mde_params(MdeErrorParams(), mde_profile, overrides)  # one-line error naming the key, before the pool
    events = check_events(events)
    with_overrides(default_scenario(), frames=frames, width=width, height=height)  # the limits, before the pool
    kw = dict(
        frames=frames,
        width=width,
        height=height,
        surface_samples=surface_samples,
        region=region,
        mde_profile=mde_profile,
        mde_overrides=overrides,
        events=events,
        extra_methods=dict(extra_methods) if extra_methods else None,
    )
    tasks = [(seed + k, tuple(methods), kw) for k in range(trajectories)]
    t0 = time.perf_counter()
    results = map_tasks(
        _trajectory_task, tasks, workers=workers, executor=executor, desc="benchmark", unit="traj", progress=progress
    )
    wall = time.perf_counter() - t0
    config = BenchmarkConfig(
        trajectories,
        seed,
        frames,
        width,
        height,
        surface_samples,
        workers,
        region or TaskRegion(),
        WORKSPACE,
        mde_profile,
        overrides or None,
        events,
    )
    return _aggregate(results, methods, wall_s=wall, config=config, extra=extra_methods)


def _aggregate(
    results: list[TrajectoryScores],
    methods: list[str],
    *,
    wall_s: float,
    config: BenchmarkConfig,
    extra: Mapping[str, MethodSpec] | None = None,
) -> BenchmarkResult:
    names = methods + list(ORACLES)
    M = len(results[0].keypoint_names)
    out_methods: dict[str, BenchmarkMethod] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices -> NaN -> null
        for m in names:
            traces = [r.scores.methods[m] for r in results]
            per_traj = np.array([np.nanmean(t.scene_error_m) for t in traces])
            kp = np.array([np.nanmean(t.keypoint_error_m, axis=0) for t in traces]).reshape(-1, M)
            cov = np.array([np.mean(t.coverage) for t in traces])
            n_frames = sum(r.scores.frames for r in results)
            mean, std = _mean_std(per_traj)
            kp_ms = [_mean_std(kp[:, j]) for j in range(M)]
            out_methods[m] = BenchmarkMethod(
                description=spec.description
                if (spec := method_spec(m, extra)) is not None
                else f"{ORACLES[m]} fitted to the frame's GT",
                oracle=m in ORACLES,
                scene_error_m=mean,
                scene_error_std_m=std,
                keypoint_error_m=tuple(a for a, _ in kp_ms),
                keypoint_error_std_m=tuple(b for _, b in kp_ms),
                coverage=float(cov.mean()),
                ms_per_frame=1000.0 * sum(t.seconds for t in traces) / max(1, n_frames),
                per_trajectory_scene_error_m=_nan_tuple(per_traj),
                breakdown=method_breakdown(traces, [r.scores.region_pixels for r in results]),
            )
        scene_trace = {
            m: np.nanmean(np.stack([r.scores.methods[m].scene_error_m for r in results]), axis=0) for m in names
        }
    first = results[0]
    traces = Traces(
        scene_error_m={m: _nan_tuple(v) for m, v in scene_trace.items()},
        seed=first.seed,
        keypoint_gt_m=tuple(_nan_tuple(row) for row in first.scores.keypoint_gt_m),
        keypoint_pred_m={m: tuple(_nan_tuple(row) for row in first.scores.methods[m].keypoint_pred_m) for m in names},
    )
    return BenchmarkResult(
        config,
        Machine.current(),
        wall_s,
        first.keypoint_names,
        tuple(r.seed for r in results),
        out_methods,
        traces,
        first.correlation,
    )


def _nan_tuple(x: np.ndarray) -> tuple[float | None, ...]:
    return tuple(finite_or_none(v) for v in np.asarray(x, dtype=np.float64).ravel())
