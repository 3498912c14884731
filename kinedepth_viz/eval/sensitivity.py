"""The sensitivity study: Table I's scene error as a function of the depth model's error parameters.

Where it sits: on top of ``benchmark.run_benchmark`` (one run per parameter value, the depth model
changed through ``mde_profile`` / ``mde_overrides``, everything else as in Table I) and
``mde_variants`` (which fields are "the spatial-bias amplitude" and "the flicker strength"). The page's
section and the figure are ``sensitivity_report``; ``results.run_results`` runs it as the part
``sensitivity`` (``sensitivity.json``).

Two sweeps, one parameter each, the other at the profile's value (issue 11, deliverable 4):

- ``spatial_bias``: ``bias_field_amp`` = 0, 3, 6, 9 % (and the profile's own value, 1 % for
  ``calibrated``);
- ``flicker``: ``flicker_log_scale_std`` and ``flicker_shift_std`` both times 0, 1, 2, 4.

The methods: the paper's variants (kf, lstm, hybrid), ``affine``, the poly2 oracle, and the best
keypoints-only preset, chosen at the profile's own point (both parameters at their profile values) of
the same run among ``keypoint_candidates()``: every preset that observes the keypoints, knows nothing
the paper's method does not (not in ``report.EXTRA_ASSUMPTIONS``) and is not already one of the
methods. Every point runs the same trajectories (seeds ``seed`` .. ``seed + N - 1``), so the numbers of
one point are paired across methods; each number is the mean ± std over the N trajectories of the
trajectory's mean scene error over its frames.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..presets import METHODS, PAPER_METHODS
from .mde_variants import FLICKER_FIELDS, SPATIAL_BIAS_FIELD
from .schema import Machine
from .schema_scores import Floats

__all__ = [
    "ORACLE",
    "SWEEPS",
    "PointScore",
    "SensitivityConfig",
    "SensitivityResult",
    "Sweep",
    "SweepPoint",
    "keypoint_candidates",
    "paired_margin",
    "run_sensitivity",
    "sweep_overrides",
]

SWEEPS: dict[str, tuple[str, ...]] = {"spatial_bias": (SPATIAL_BIAS_FIELD,), "flicker": FLICKER_FIELDS}
"""Sweep name -> the ``MdeErrorParams`` fields it sets: the amplitude itself (spatial_bias), or the
profile's values times a factor (flicker)."""

ORACLE = "oracle_poly2"
"""The oracle drawn beside the methods (the per-frame poly2 fit to the frame's own ground truth)."""


def keypoint_candidates(exclude: Sequence[str] = ()) -> tuple[str, ...]:
    """Presets that observe only the keypoints (anchored to the static scene or not) and know only what
    the paper's method knows, minus ``exclude``."""
    from .report import EXTRA_ASSUMPTIONS

    return tuple(
        m
        for m, s in METHODS.items()
        if s.observation == "keypoints" and m not in EXTRA_ASSUMPTIONS and m not in exclude
    )


@dataclasses.dataclass(frozen=True)
class SensitivityConfig:
    """What the study runs: sizes, methods and the two sweeps' values."""

    trajectories: int = 8
    """Trajectories N per point (seeds ``seed`` .. ``seed + N - 1``, the same at every point)."""
    frames: int = 60
    """Frames per trajectory."""
    seed: int = 0
    """First trajectory seed."""
    width: int = 320
    """Image width, pixels."""
    height: int = 240
    """Image height, pixels."""
    workers: int = 1
    """Worker processes of each point's run (the result does not depend on it)."""
    profile: str = "calibrated"
    """The depth-model profile swept around."""
    methods: tuple[str, ...] = (*PAPER_METHODS, "affine")
    """Presets run at every point (the poly2 oracle always is)."""
    candidates: tuple[str, ...] | None = None
    """Presets the best keypoints-only one is chosen from at the profile's point (None:
    ``keypoint_candidates(methods)``; empty: no choice)."""
    bias_amplitudes: tuple[float, ...] = (0.0, 0.03, 0.06, 0.09)
    """Values of ``bias_field_amp`` (the profile's own value is added)."""
    flicker_factors: tuple[float, ...] = (0.0, 1.0, 2.0, 4.0)
    """Factors on the profile's flicker stds (1 is added)."""

    def __post_init__(self) -> None:
        for name in ("trajectories", "frames", "width", "height", "workers"):
            if not getattr(self, name) >= 1:
                raise ValueError(f"sensitivity {name}: must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"sensitivity seed: must be >= 0, got {self.seed}")
        for name in ("bias_amplitudes", "flicker_factors"):
            if any(not 0 <= v < 1e3 for v in getattr(self, name)):
                raise ValueError(f"sensitivity {name}: every value must be >= 0, got {getattr(self, name)}")

    def candidate_methods(self) -> tuple[str, ...]:
        """The presets the best keypoints-only one is chosen from."""
        return keypoint_candidates(self.methods) if self.candidates is None else self.candidates

    def to_json(self) -> dict[str, Any]:
        return {
            f.name: (list(v) if isinstance(v, tuple) else v)
            for f in dataclasses.fields(self)
            for v in [getattr(self, f.name)]
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SensitivityConfig:
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


@dataclasses.dataclass(frozen=True)
class PointScore:
    """One method's scene error at one point of a sweep."""

    scene_error_m: float | None
    """Mean over trajectories of each trajectory's mean scene error, metres (None: never scored)."""
    scene_error_std_m: float | None
    """Its std over the trajectories."""
    per_trajectory_scene_error_m: Floats
    """(N,) each trajectory's mean scene error, in ``SensitivityResult.seeds`` order."""

    def to_json(self) -> dict[str, Any]:
        return {
            "scene_error_m": self.scene_error_m,
            "scene_error_std_m": self.scene_error_std_m,
            "per_trajectory_scene_error_m": list(self.per_trajectory_scene_error_m),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> PointScore:
        return cls(d["scene_error_m"], d["scene_error_std_m"], tuple(d["per_trajectory_scene_error_m"]))


@dataclasses.dataclass(frozen=True)
class SweepPoint:
    """One value of a swept parameter and every method's score there."""

    value: float
    """The amplitude (``spatial_bias``, a fraction of disparity) or the factor on the profile's flicker."""
    overrides: dict[str, float]
    """The ``MdeErrorParams`` fields set on the profile at this point (as passed to ``run_benchmark``)."""
    at_profile: bool
    """True at the profile's own point (both parameters at the profile's values): the candidates ran here."""
    wall_s: float
    """Wall time of this point's run, seconds (0 for a point shared with the other sweep, counted there)."""
    methods: dict[str, PointScore]
    """Method -> its score; the oracle included."""

    def to_json(self) -> dict[str, Any]:
        return {
            "value": self.value,
            "overrides": dict(self.overrides),
            "at_profile": self.at_profile,
            "wall_s": self.wall_s,
            "methods": {m: s.to_json() for m, s in self.methods.items()},
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SweepPoint:
        return cls(
            d["value"],
            dict(d["overrides"]),
            d["at_profile"],
            d["wall_s"],
            {m: PointScore.from_json(s) for m, s in d["methods"].items()},
        )


@dataclasses.dataclass(frozen=True)
class Sweep:
    """One parameter swept, the other at the profile's value."""

    name: str
    """A key of ``SWEEPS``."""
    fields: tuple[str, ...]
    """The ``MdeErrorParams`` fields it sets."""
    profile_value: float
    """The profile's own value of the swept parameter (its amplitude; factor 1 for flicker)."""
    points: tuple[SweepPoint, ...]
    """In increasing value."""

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "fields": list(self.fields),
            "profile_value": self.profile_value,
            "points": [p.to_json() for p in self.points],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Sweep:
        return cls(
            d["name"], tuple(d["fields"]), d["profile_value"], tuple(SweepPoint.from_json(p) for p in d["points"])
        )


@dataclasses.dataclass(frozen=True)
class SensitivityResult:
    """``run_sensitivity``'s result (``sensitivity.json``)."""

    config: SensitivityConfig
    """What it ran."""
    machine: Machine
    """Where it ran."""
    wall_s: float
    """Wall-clock time of the whole study, seconds."""
    seeds: tuple[int, ...]
    """The trajectories' seeds, in the order of every per-trajectory list."""
    best_keypoints: str | None
    """The best keypoints-only candidate at the profile's point (None: no candidates)."""
    methods: tuple[str, ...]
    """The methods of the sweeps' tables and figure: ``config.methods``, ``best_keypoints``, the oracle."""
    sweeps: tuple[Sweep, ...]
    """``spatial_bias`` then ``flicker``."""
    produced_by: str | None = None
    """The command that produced it (set by ``results.run_results``; not written when None)."""

    def to_json(self) -> dict[str, Any]:
        d = {
            "config": self.config.to_json(),
            "machine": self.machine.to_json(),
            "wall_s": self.wall_s,
            "seeds": list(self.seeds),
            "best_keypoints": self.best_keypoints,
            "methods": list(self.methods),
            "sweeps": [s.to_json() for s in self.sweeps],
        }
        if self.produced_by is not None:
            d["produced_by"] = self.produced_by
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> SensitivityResult:
        return cls(
            SensitivityConfig.from_json(d["config"]),
            Machine.from_json(d["machine"]),
            d["wall_s"],
            tuple(d["seeds"]),
            d["best_keypoints"],
            tuple(d["methods"]),
            tuple(Sweep.from_json(s) for s in d["sweeps"]),
            d.get("produced_by"),
        )

    def sweep(self, name: str) -> Sweep:
        """The sweep called ``name``."""
        return next(s for s in self.sweeps if s.name == name)


def sweep_overrides(config: SensitivityConfig) -> dict[str, list[tuple[float, dict[str, float]]]]:
    """Sweep name -> [(value, the fields it sets)] in increasing value, the profile's value included."""
    from ..sim.mde_profiles import resolve_profile

    base = resolve_profile(config.profile)
    amp = getattr(base, SPATIAL_BIAS_FIELD)
    amps = sorted({float(a) for a in config.bias_amplitudes} | {float(amp)})
    factors = sorted({float(k) for k in config.flicker_factors} | {1.0})
    return {
        "spatial_bias": [(a, {SPATIAL_BIAS_FIELD: a}) for a in amps],
        "flicker": [(k, {f: k * getattr(base, f) for f in FLICKER_FIELDS}) for k in factors],
    }


def _scores(bench: Any) -> dict[str, PointScore]:  # bench: schema.BenchmarkResult
    return {
        m: PointScore(v.scene_error_m, v.scene_error_std_m, v.per_trajectory_scene_error_m)
        for m, v in bench.methods.items()
        if not v.oracle or m == ORACLE
    }


def _best(scores: dict[str, PointScore], names: Sequence[str]) -> str | None:
    cands = [(s.scene_error_m, m) for m, s in scores.items() if m in names and s.scene_error_m is not None]
    return min(cands)[1] if cands else None


def run_sensitivity(
    config: SensitivityConfig = SensitivityConfig(), *, progress: bool = False, executor: Any = None
) -> SensitivityResult:
    """Run both sweeps: one ``run_benchmark`` per distinct depth model, the profile's point first.

    ``executor`` (``parallel.Executor``) runs each benchmark's trajectories; the result does not depend on it.

    The profile's point (both parameters at the profile's values) is shared by the two sweeps and run
    once, with the candidates too; the best of them there joins the methods of every other point.

    Raises:
        ValueError / MdeParamError: a bad config, method, profile or a value out of an effect's range
            (checked for every point before anything runs).
    """
    from ..presets import check_methods
    from ..sim.mde_profiles import resolve_profile
    from .benchmark import run_benchmark

    methods = check_methods(config.methods)
    named = config.candidate_methods()
    candidates = [m for m in check_methods(named) if m not in methods] if named else []
    plan = sweep_overrides(config)
    params = {(name, v): resolve_profile(config.profile, o) for name, pts in plan.items() for v, o in pts}
    base = resolve_profile(config.profile)
    kw = dict(
        trajectories=config.trajectories,
        seed=config.seed,
        frames=config.frames,
        width=config.width,
        height=config.height,
        workers=config.workers,
        executor=executor,
        progress=progress,
        mde_profile=config.profile,
    )
    t0 = time.perf_counter()
    bench = run_benchmark([*methods, *candidates], **kw, mde_overrides={})
    seeds = tuple(bench.seeds)
    profile_point = SweepPoint(0.0, {}, True, round(bench.wall_s, 1), _scores(bench))
    best = _best(profile_point.methods, candidates)
    shown = [*methods, *([best] if best else [])]
    done: dict[Any, SweepPoint] = {base: profile_point}
    counted: set[Any] = set()  # a shared point's wall time is counted where it first appears
    sweeps = []
    for name, pts in plan.items():
        points = []
        for value, overrides in pts:
            p = params[(name, value)]
            if p in done:  # the profile's point, or an equal depth model of the other sweep
                prev = done[p]
                points.append(
                    SweepPoint(value, overrides, prev.at_profile, 0.0 if p in counted else prev.wall_s, prev.methods)
                )
                counted.add(p)
                continue
            res = run_benchmark(shown, **kw, mde_overrides=overrides)
            done[p] = point = SweepPoint(value, overrides, False, round(res.wall_s, 1), _scores(res))
            counted.add(p)
            points.append(point)
        profile_value = getattr(base, SPATIAL_BIAS_FIELD) if name == "spatial_bias" else 1.0
        sweeps.append(Sweep(name, SWEEPS[name], float(profile_value), tuple(points)))
    return SensitivityResult(
        config, Machine.current(), round(time.perf_counter() - t0, 1), seeds, best, (*shown, ORACLE), tuple(sweeps)
    )


def paired_margin(point: SweepPoint, a: str, b: str) -> tuple[float, float, int] | None:
    """Mean and std over trajectories of (b - a) scene error, metres, and n: how far ``a`` is ahead of ``b``."""
    xa = np.array([np.nan if v is None else v for v in point.methods[a].per_trajectory_scene_error_m], dtype=float)
    xb = np.array([np.nan if v is None else v for v in point.methods[b].per_trajectory_scene_error_m], dtype=float)
    d = (xb - xa)[np.isfinite(xa) & np.isfinite(xb)]
    if d.size == 0:
        return None
    return float(d.mean()), float(d.std()), int(d.size)
