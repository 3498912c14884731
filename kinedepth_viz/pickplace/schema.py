"""The result of ``run.run_pick_place`` as frozen dataclasses: ``PickPlaceResult`` (Table II) of
``PickPlaceMethod`` rows of ``TrialResult`` trials.

``to_json()`` gives the dict written as ``pickplace.json`` (key order as written; a trial has only the
keys of the phases it reached); ``from_json(d)`` is its inverse, ``from_json(d).to_json() == d``, so a
saved result re-renders exactly (``pickplace.report.markdown_pickplace``). Distances are in millimetres.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ..eval.intervals import wilson_interval
from .config import TaskConfig
from .task import Placement

__all__ = ["PickPlaceMethod", "PickPlaceResult", "TrialResult"]


def _plain(obj: Any) -> dict[str, Any]:
    """A flat dataclass's fields, tuples as lists (JSON)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(obj).items()}


def _tuple(v: Any) -> Any:
    return tuple(_tuple(x) for x in v) if isinstance(v, list) else v


def _tuples(d: dict[str, Any]) -> dict[str, Any]:
    """Inverse of ``_plain``: lists (nested ones too, e.g. ``TaskConfig.mde_overrides``) back to tuples."""
    return {k: _tuple(v) for k, v in d.items()}


# The keys of a trial after its grasp check, in the order written; the place details only after a grasp.
_GRASP_KEYS = (
    "grasp",
    "grasp_reason",
    "grasp_error_mm",
    "grasp_yaw_error_deg",
    "marker_goal_error_mm",
    "penetration_mm",
    "depth_diff_m",
    "place",
    "place_reason",
    "release_error_mm",
)
_PLACE_KEYS = ("release_height_above_rim_mm", "cup_goal_error_mm", "cup_image_goal_error_mm")
_END_KEYS = ("success", "reason", "steps", "state_error_mm_median", "stage_s")
_DERIVED_METHOD_KEYS = ("success_ci95", "by_config_ci95", "grasp_ci95")


@dataclasses.dataclass(frozen=True)
class TrialResult:
    """One closed-loop trial (``episode.Episode.run``). The details are None for the phases it did not
    reach: all of them when marker or cup was not detected (``reason == "not_detected"``), the
    placing's after a failed grasp."""

    trial: int
    """Trial index k (its placement is ``PickPlaceResult.placements[k]``)."""
    config: str
    """Its placement's configuration: easy, intermediate or hard."""
    success: bool
    """Grasp and place both succeeded."""
    grasp: bool
    """The closed fingers enclose the marker (``task.grasp_check``)."""
    place: bool
    """The marker was released into the cup (``task.place_check``)."""
    reason: str
    """"ok", or why it failed: "not_detected", the grasp's or the place's reason."""
    steps: int
    """Control steps (frames) run."""
    wall_s: float
    """Wall-clock time of the trial, seconds."""
    grasp_reason: str | None = None
    """The grasp check's verdict ("ok" or the failed tolerance)."""
    grasp_error_mm: tuple[float, float, float] | None = None
    """True marker centre in the TCP frame at the grasp (x along the hand's x, y closing, z down), mm."""
    grasp_yaw_error_deg: float | None = None
    """Angle between the marker axis and the hand's x axis at the grasp, degrees in [0, 90]."""
    marker_goal_error_mm: float | None = None
    """Distance of the estimated 3D grasp goal to the true marker at the grasp."""
    penetration_mm: float | None = None
    """Deepest commanded fingertip depth below the table top before the grasp (compliant contact; 0: the hand
    never pressed on the table; None: not recorded, rigid contact or a result written before it existed)."""
    depth_diff_m: float | None = None
    """Running mean of the regressor's depth difference marker - γ^x in the image-space final approach, m
    (None: not measured)."""
    place_reason: str | None = None
    """The place check's verdict ("no_grasp" after a failed grasp)."""
    release_error_mm: float | None = None
    """Horizontal distance of the marker centre from the cup axis at the release (None: no grasp)."""
    release_height_above_rim_mm: float | None = None
    """The marker's lowest point above the cup rim at the release."""
    cup_goal_error_mm: float | None = None
    """Horizontal distance of the regressor's cup goal to the true cup axis."""
    cup_image_goal_error_mm: float | None = None
    """Horizontal distance of the image-space cup goal (``+tablecup``) to the cup axis (None: no image-space cup goal)."""
    state_error_mm_median: float | None = None
    """Median distance of the regressor-based end-effector state x̂ to the true TCP over the trial (None: none)."""
    stage_s: dict[str, float] | None = None
    """Seconds per stage of the loop (render, depth_model, keypoints, estimator, goals_state, control; None:
    a result written before it was recorded)."""

    @property
    def detected(self) -> bool:
        """Marker and cup were found after the warm-up (the grasp was attempted)."""
        return self.grasp_reason is not None

    def to_json(self) -> dict[str, Any]:
        if not self.detected:
            keys: tuple[str, ...] = ("success", "grasp", "place", "reason", "steps", "stage_s")
        else:
            keys = _GRASP_KEYS + (_PLACE_KEYS if self.grasp else ()) + _END_KEYS
        d = {k: getattr(self, k) for k in (*keys, "wall_s", "trial", "config")}
        for k in ("penetration_mm", "stage_s"):  # results written before these existed keep their keys
            if k in d and d[k] is None:
                del d[k]
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrialResult:
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown trial field(s) {sorted(unknown)}")
        return cls(**_tuples(d))


@dataclasses.dataclass(frozen=True)
class PickPlaceMethod:
    """One method's row of Table II over all trials."""

    success_rate: float
    """Fraction of trials with grasp and place (4 decimals)."""
    by_config: dict[str, float | None]
    """Configuration -> its success rate (None: no trial of it)."""
    trials: int
    """Trials run."""
    grasp_rate: float
    """Fraction of trials with a successful grasp."""
    place_rate_given_grasp: float | None
    """Fraction of the grasped trials that were placed (None: no grasp)."""
    median_grasp_lateral_error_mm: float | None
    """Median |grasp_error_mm[1]| (across the fingers) over the trials that reached the grasp."""
    median_release_error_mm: float | None
    """Median release error over the trials that released the marker."""
    per_trial: tuple[TrialResult, ...]
    """Every trial, in trial order."""

    def successes(self, config: str | None = None) -> tuple[int, int]:
        """(successful trials, trials), of one configuration or of all."""
        sel = [t.success for t in self.per_trial if config is None or t.config == config]
        return sum(sel), len(sel)

    def interval(self, config: str | None = None) -> tuple[float, float] | None:
        """Wilson 95 % interval of the success rate (of one configuration), None without trials."""
        k, n = self.successes(config)
        return wilson_interval(k, n) if n else None

    def grasp_interval(self) -> tuple[float, float] | None:
        """Wilson 95 % interval of the grasp rate."""
        n = len(self.per_trial)
        return wilson_interval(sum(t.grasp for t in self.per_trial), n) if n else None

    def to_json(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

        def ci(x: tuple[float, float] | None) -> list[float] | None:
            return None if x is None else [round(x[0], 4), round(x[1], 4)]

        derived = {  # derived from per_trial; written for readers of the JSON, dropped again by from_json
            "success_ci95": ci(self.interval()),
            "by_config_ci95": {c: ci(self.interval(c)) for c in self.by_config},
            "grasp_ci95": ci(self.grasp_interval()),
        }
        per = [t.to_json() for t in self.per_trial]
        return {**d, **derived, "by_config": dict(self.by_config), "per_trial": per}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> PickPlaceMethod:
        d = {k: v for k, v in d.items() if k not in _DERIVED_METHOD_KEYS}
        return cls(
            **{
                **d,
                "by_config": dict(d["by_config"]),
                "per_trial": tuple(TrialResult.from_json(t) for t in d["per_trial"]),
            }
        )


@dataclasses.dataclass(frozen=True)
class PickPlaceResult:
    """``run_pick_place``'s result: every method on the same placements (``pickplace.json``)."""

    methods: dict[str, PickPlaceMethod]
    """Method name (with its approach suffix) -> its row, in the order asked for."""
    trials: int
    """Placements per method."""
    seed: int
    """Seed of the placements and the simulated depth model."""
    placements: tuple[Placement, ...]
    """The trials' placements, in trial order."""
    task: TaskConfig
    """The controller's settings."""
    wall_s: float
    """Wall-clock time of the whole run, seconds."""
    workers: int | None = None
    """Worker processes (recorded by ``run_pick_place``; None in files written before it recorded them)."""
    produced_by: str | None = None
    """The command that produced it (set by ``results.run_results``; not written when None)."""

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "methods": {m: v.to_json() for m, v in self.methods.items()},
            "trials": self.trials,
            "seed": self.seed,
            "placements": [_plain(p) for p in self.placements],
            "task": _plain(self.task),
            "wall_s": self.wall_s,
        }
        if self.workers is not None:
            d["workers"] = self.workers
        if self.produced_by is not None:
            d["produced_by"] = self.produced_by
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> PickPlaceResult:
        return cls(
            {m: PickPlaceMethod.from_json(v) for m, v in d["methods"].items()},
            d["trials"],
            d["seed"],
            tuple(Placement(**_tuples(p)) for p in d["placements"]),
            TaskConfig(**_tuples(d["task"])),
            d["wall_s"],
            d.get("workers"),
            d.get("produced_by"),
        )
