"""A method's scores summarised beyond its mean: medians and tail, the scene error in parts, the NIS.

``ScoreBreakdown`` is one method's (or oracle's) summary, a field of both ``schema.BenchmarkMethod``
(over trajectories) and ``schema.RecordingMethod`` (over a recording's frames); ``summary`` computes
it from the per-frame traces of ``scoring.score_frames``. Same JSON rules as ``schema``: ``to_json()``
gives lists, floats and None (null) where nothing could be computed, ``from_json`` is its inverse.
Errors in metres.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from .metrics import TaskRegion

__all__ = ["ErrorStats", "Floats", "NisStats", "ScoreBreakdown", "finite_or_none"]

Floats = tuple[float | None, ...]
"""A JSON list of numbers, None (null) where a value could not be computed."""


def finite_or_none(x: float) -> float | None:
    """``float(x)``, or None (JSON null) where ``x`` is NaN or infinite (strict JSON has neither)."""
    x = float(x)
    return x if math.isfinite(x) else None


@dataclasses.dataclass(frozen=True)
class ErrorStats:
    """One error (a region's mean |Ẑ - Z_gt| per frame) summarised over the scored frames.

    "Trajectory" is one simulated trajectory of a benchmark; a recording is one trajectory.
    """

    mean_m: float | None
    """Benchmark: mean over trajectories of each trajectory's mean over its frames (Table I's number);
    recording: mean over the scored frames."""
    std_m: float | None
    """Std of the same: over trajectories (benchmark) or over frames (recording)."""
    trajectory_median_m: float | None
    """Median over trajectories of each trajectory's mean over its frames (a recording: its mean)."""
    frame_median_m: float | None
    """Median of the per-frame errors, the frames of every trajectory pooled."""
    frame_p90_m: float | None
    """90th percentile of the same per-frame errors (the tail)."""
    frames: int
    """Scored frames with a finite error (the region had pixels and a prediction)."""
    pixel_fraction: float | None
    """Mean over scored frames of the region's pixels with finite GT, as a fraction of the image."""

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ErrorStats:
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class NisStats:
    """Consistency of a Kalman-type estimator: NIS = yᵀ S⁻¹ y of each update, over its n keypoints.

    For a filter whose noise model is right, NIS ~ χ²_n: NIS/n has mean 1 and falls in the central
    ``band`` interval of χ²_n / n on that fraction of the updates.
    """

    updates: int
    """Scored frames on which the estimator ran an update (and reported its NIS)."""
    mean_dof: float
    """Mean n over those updates."""
    mean_nis_per_dof: float | None
    """Mean of NIS/n over the updates (1 for a consistent filter)."""
    median_nis_per_dof: float | None
    """Median of NIS/n over the updates."""
    in_band_fraction: float | None
    """Fraction of the updates whose NIS lies in the central ``band`` interval of χ²_n."""
    band: float = 0.95
    """Probability of that interval."""

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> NisStats:
        return cls(**d)


@dataclasses.dataclass(frozen=True)
class ScoreBreakdown:
    """One method's summary beside its mean: medians, the scene error in parts and the NIS."""

    scene: ErrorStats
    """The task-region scene error (its ``mean_m`` and ``std_m`` are ``scene_error_m`` and its std)."""
    regions: dict[str, ErrorStats]
    """Region of ``parts.REGIONS`` -> its error: robot, table and objects pixels of the task region and
    room pixels of the whole image (by segmentation), task-region pixels inside / outside the visible
    keypoints' GT depth span, and the ``parts.WORKSPACE`` box."""
    keypoint_frame_median_m: Floats
    """(M,) median over every scored frame where the keypoint is visible of |Ẑ - Z_gt| at it."""
    nis: NisStats | None
    """None: the estimator reports no NIS (no innovation covariance: the LSTM, the per-frame least
    squares, the oracles) or never ran an update."""

    def to_json(self) -> dict[str, Any]:
        return {
            "scene": self.scene.to_json(),
            "regions": {r: s.to_json() for r, s in self.regions.items()},
            "keypoint_frame_median_m": list(self.keypoint_frame_median_m),
            "nis": None if self.nis is None else self.nis.to_json(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ScoreBreakdown:
        return cls(
            ErrorStats.from_json(d["scene"]),
            {r: ErrorStats.from_json(s) for r, s in d["regions"].items()},
            tuple(d["keypoint_frame_median_m"]),
            None if d["nis"] is None else NisStats.from_json(d["nis"]),
        )


# ------------------------------------------------------------------------------------ JSON helpers
def row_json(row: Any) -> dict[str, Any]:
    """A method row's JSON: tuples as lists, ``breakdown`` as its JSON and only when set."""
    d = {
        f.name: (list(v) if isinstance(v, tuple) else v)
        for f in dataclasses.fields(row)
        if f.name != "breakdown"
        for v in [getattr(row, f.name)]
    }
    if row.breakdown is not None:
        d["breakdown"] = row.breakdown.to_json()
    return d


def row_kwargs(d: dict[str, Any]) -> dict[str, Any]:
    """The inverse of ``row_json``, as keyword arguments."""
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k != "breakdown"}
    return {**kw, "breakdown": ScoreBreakdown.from_json(d["breakdown"]) if d.get("breakdown") is not None else None}


def region_json(region: TaskRegion) -> dict[str, list[float]]:
    return {"lower_base": list(region.lower_base), "upper_base": list(region.upper_base)}


def region_from_json(d: dict[str, Any]) -> TaskRegion:
    return TaskRegion(tuple(d["lower_base"]), tuple(d["upper_base"]))


def rows_json(x: tuple[Floats, ...]) -> list[list[float | None]]:
    return [list(r) for r in x]
