"""The results of the evaluations as frozen dataclasses: ``BenchmarkResult`` (``benchmark.run_benchmark``,
Table I), ``RecordingEvaluation`` (``recording_eval.evaluate_recording``) and ``FitTable``
(``recording_eval.fit_table``).

Each has ``to_json()``, the dict that is written as JSON (lists, floats, None for what could not be
scored; key order as written), and ``from_json(d)``, its inverse: ``from_json(d).to_json() == d`` for a
saved file, so a result re-read from disk renders exactly as the one that was computed. Errors are in
metres, times in seconds or milliseconds as named; "mean ± std" is over trajectories (benchmark) or
over scored frames (recording). Medians, the scene error in parts and the NIS of each method are its
``breakdown`` (``schema_scores.ScoreBreakdown``); fields added later have defaults and are written only
when set, so an older file still reads and round-trips.
"""

from __future__ import annotations

import dataclasses
import os
import platform
from typing import Any

from .metrics import TaskRegion
from .schema_figures import Correlation
from .schema_scores import Floats, ScoreBreakdown, region_from_json, region_json, row_json, row_kwargs, rows_json

__all__ = ["BenchmarkConfig", "BenchmarkMethod", "BenchmarkResult", "Machine", "Traces"]


# ------------------------------------------------------------------------------------ benchmark
@dataclasses.dataclass(frozen=True)
class BenchmarkConfig:
    """The arguments of a ``run_benchmark`` call."""

    trajectories: int
    """Simulated trajectories N, seeds ``seed`` .. ``seed + N - 1``."""
    seed: int
    """First trajectory seed."""
    frames: int
    """Frames per trajectory."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""
    surface_samples: int
    """Robot-surface pixels per frame of the ``*_surface`` methods."""
    workers: int
    """Worker processes (the result does not depend on it)."""
    region: TaskRegion
    """Task-space box of the scene error."""
    workspace: TaskRegion | None = None
    """The workspace box of the ``workspace`` region (None: a result from before it was scored)."""
    mde_profile: str | None = None
    """The depth-model profile asked for (None: the default scenario's; not written when None)."""
    mde_overrides: dict[str, float] | None = None
    """``MdeErrorParams`` field -> value replacing the profile's (not written when None)."""
    events: tuple[str, ...] = ()
    """Scene events of every trajectory, names of ``sim.events.EVENTS`` (not written when none)."""

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "workspace"}
        d = {k: v for k, v in d.items() if v is not None or k not in ("mde_profile", "mde_overrides")}
        d = {**d, "region": region_json(self.region)}
        d = {k: v for k, v in d.items() if k != "events"} if not self.events else {**d, "events": list(self.events)}
        return d if self.workspace is None else {**d, "workspace": region_json(self.workspace)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> BenchmarkConfig:
        ws = d.get("workspace")
        return cls(
            **{
                **d,
                "region": region_from_json(d["region"]),
                "workspace": None if ws is None else region_from_json(ws),
                "events": tuple(d.get("events", ())),
            }
        )


@dataclasses.dataclass(frozen=True)
class Machine:
    """Where a benchmark ran (its wall time depends on it)."""

    cpus: int | None
    """``os.cpu_count()``."""
    platform: str
    """``platform.platform()``."""
    python: str
    """Python version, e.g. ``3.11.7``."""
    processor: str
    """``platform.processor()`` or, if empty, ``platform.machine()``."""

    @classmethod
    def current(cls) -> Machine:
        """This machine."""
        return cls(
            os.cpu_count(), platform.platform(), platform.python_version(), platform.processor() or platform.machine()
        )

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Machine:
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class BenchmarkMethod:
    """One method's (or oracle's) row of Table I: each trajectory's mean over its frames, then mean ± std
    over the trajectories."""

    description: str
    """What the method is (its preset's description, or the oracle's family)."""
    oracle: bool
    """True for a bound fitted to each frame's own GT, not a method."""
    scene_error_m: float | None
    """Mean scene error |Ẑ - Z_gt| over the task region, metres (None: never scored)."""
    scene_error_std_m: float | None
    """Its std over trajectories."""
    keypoint_error_m: Floats
    """(M,) mean |Ẑ - Z_gt| at each keypoint, metres, in ``BenchmarkResult.keypoint_names`` order."""
    keypoint_error_std_m: Floats
    """(M,) its std over trajectories."""
    coverage: float
    """Mean fraction of task-region pixels with a finite prediction."""
    ms_per_frame: float
    """Estimator step + metric-depth map (or oracle fit) per frame, milliseconds (wall clock)."""
    per_trajectory_scene_error_m: Floats
    """(N,) each trajectory's mean scene error, in ``BenchmarkResult.seeds`` order."""
    breakdown: ScoreBreakdown | None = None
    """Medians, tail, the scene error in parts and the NIS, spread over trajectories (None: an older result)."""

    def to_json(self) -> dict[str, Any]:
        return row_json(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> BenchmarkMethod:
        return cls(**row_kwargs(d))


@dataclasses.dataclass(frozen=True)
class Traces:
    """Per-frame curves of the figures."""

    scene_error_m: dict[str, Floats]
    """Method -> (T,) scene error per frame, mean over the trajectories, metres."""
    seed: int
    """The trajectory of the keypoint curves (the first one)."""
    keypoint_gt_m: tuple[Floats, ...]
    """(T, M) GT depth at each visible keypoint on trajectory ``seed``, metres (None: not visible)."""
    keypoint_pred_m: dict[str, tuple[Floats, ...]]
    """Method -> (T, M) its predicted depth at each visible keypoint on trajectory ``seed``, metres."""

    def to_json(self) -> dict[str, Any]:
        return {
            "scene_error_m": {m: list(v) for m, v in self.scene_error_m.items()},
            "seed": self.seed,
            "keypoint_gt_m": rows_json(self.keypoint_gt_m),
            "keypoint_pred_m": {m: rows_json(v) for m, v in self.keypoint_pred_m.items()},
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Traces:
        return cls(
            {m: tuple(v) for m, v in d["scene_error_m"].items()},
            d["seed"],
            tuple(tuple(r) for r in d["keypoint_gt_m"]),
            {m: tuple(tuple(r) for r in v) for m, v in d["keypoint_pred_m"].items()},
        )


@dataclasses.dataclass(frozen=True)
class BenchmarkResult:
    """``run_benchmark``'s result: Table I over simulated trajectories (``benchmark.json``)."""

    config: BenchmarkConfig
    """The arguments it ran with."""
    machine: Machine
    """Where it ran."""
    wall_s: float
    """Wall-clock time of the whole run, seconds."""
    keypoint_names: tuple[str, ...]
    """The M keypoints scored, in the order of every keypoint list."""
    seeds: tuple[int, ...]
    """The trajectories' seeds, in the order of every per-trajectory list."""
    methods: dict[str, BenchmarkMethod]
    """Method -> its row: the methods in the order asked for, then the oracles."""
    traces: Traces
    """Per-frame curves of the figures."""
    correlation: Correlation | None
    """The correlation figure's samples."""
    produced_by: str | None = None
    """The command that produced it (set by ``results.run_results``; not written when None)."""

    def to_json(self) -> dict[str, Any]:
        d = {
            "config": self.config.to_json(),
            "machine": self.machine.to_json(),
            "wall_s": self.wall_s,
            "keypoint_names": list(self.keypoint_names),
            "seeds": list(self.seeds),
            "methods": {m: v.to_json() for m, v in self.methods.items()},
            "traces": self.traces.to_json(),
            "correlation": None if self.correlation is None else self.correlation.to_json(),
        }
        if self.produced_by is not None:
            d["produced_by"] = self.produced_by
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> BenchmarkResult:
        return cls(
            BenchmarkConfig.from_json(d["config"]),
            Machine.from_json(d["machine"]),
            d["wall_s"],
            tuple(d["keypoint_names"]),
            tuple(d["seeds"]),
            {m: BenchmarkMethod.from_json(v) for m, v in d["methods"].items()},
            Traces.from_json(d["traces"]),
            None if d["correlation"] is None else Correlation.from_json(d["correlation"]),
            d.get("produced_by"),
        )
