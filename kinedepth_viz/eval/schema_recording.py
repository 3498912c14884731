"""Typed results of a recording's evaluation: ``evaluate_recording`` (``RecordingEvaluation``) and the
curve-fit table ``fit_table`` (``FitTable``), each with ``to_json()`` / ``from_json()``."""

from __future__ import annotations

import dataclasses
from typing import Any

from .metrics import TaskRegion
from .schema_scores import Floats, ScoreBreakdown, region_from_json, region_json, row_json, row_kwargs


@dataclasses.dataclass(frozen=True)
class RecordingMethod:
    """One method's (or oracle's) errors on a recording: mean (std) over the scored frames."""

    keypoint_error_m: Floats
    """(M,) mean |Ẑ - Z_gt| at each keypoint, metres (None: the keypoint was never visible)."""
    keypoint_error_std_m: Floats
    """(M,) its std over the frames where the keypoint was visible."""
    keypoint_frames: tuple[int, ...]
    """(M,) frames in which each keypoint was visible and scored."""
    scene_error_m: float | None
    """Mean scene error |Ẑ - Z_gt| over the task region, metres (None: nothing scored)."""
    scene_error_std_m: float | None
    """Its std over the frames."""
    scene_coverage: float | None
    """Mean fraction of task-region pixels with a finite prediction."""
    final_beta: tuple[float, ...] | None
    """Regressor parameters after the last frame (None: an oracle that never had pixels to fit)."""
    ms_per_frame: float
    """Estimator step + metric-depth map (or oracle fit) per frame, milliseconds (wall clock)."""
    breakdown: ScoreBreakdown | None = None
    """Medians, tail, the scene error in parts and the NIS, spread over frames (None: an older result)."""

    def to_json(self) -> dict[str, Any]:
        return row_json(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RecordingMethod:
        return cls(**row_kwargs(d))


@dataclasses.dataclass(frozen=True)
class RecordingEvaluation:
    """``evaluate_recording``'s result (the CLI's ``eval --json``)."""

    data: str
    """The recording (or the label of the frame source)."""
    frames: int
    """Frames stepped."""
    scored_frames: int
    """Frames scored (after ``skip_frames``)."""
    keypoint_names: tuple[str, ...]
    """The M keypoints, in the order of every keypoint list."""
    region: TaskRegion
    """Task-space box of the scene error."""
    methods: dict[str, RecordingMethod]
    """Method -> its errors: the estimators in the order asked for, then the oracles."""
    workspace: TaskRegion | None = None
    """The workspace box of the ``workspace`` region (None: a result from before it was scored)."""
    anchoring: dict[str, Any] | None = None
    """With an ``*_anchored`` method: the static-scene anchoring of every stepped frame
    (``core.anchoring.AnchorTrack.to_json``: scale, shift, inlier_frac, status, reason, and a one-line
    summary of the re-anchored and unavailable frames); None otherwise."""
    skipped: tuple[tuple[int, str], ...] = ()
    """(frame, "<field>: <reason>") of each frame that could not be read and was skipped (not stepped)."""

    def to_json(self) -> dict[str, Any]:
        d = {
            "data": self.data,
            "frames": self.frames,
            "scored_frames": self.scored_frames,
            "skipped_frames": len(self.skipped),
            "skipped": skipped_json(self.skipped),
            "keypoint_names": list(self.keypoint_names),
            "region": region_json(self.region),
            "methods": {m: v.to_json() for m, v in self.methods.items()},
        }
        if self.workspace is not None:
            d["workspace"] = region_json(self.workspace)
        if self.anchoring is not None:
            d["anchoring"] = self.anchoring
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RecordingEvaluation:
        ws = d.get("workspace")
        return cls(
            d["data"],
            d["frames"],
            d["scored_frames"],
            tuple(d["keypoint_names"]),
            region_from_json(d["region"]),
            {m: RecordingMethod.from_json(v) for m, v in d["methods"].items()},
            None if ws is None else region_from_json(ws),
            d.get("anchoring"),
            skipped_from_json(d.get("skipped", [])),
        )


@dataclasses.dataclass(frozen=True)
class FamilyFit:
    """One regressor family's row of the curve-fit table."""

    fit_percent: float | None
    """100 R² of one fit to the samples of all frames (pooled)."""
    fit_percent_per_frame: float | None
    """Mean over frames of 100 R² of a fit to each frame alone."""
    beta: Floats
    """The pooled fit's parameters β."""
    in_paper: bool
    """Whether the paper's curve-fit table has this family."""

    def to_json(self) -> dict[str, Any]:
        return {
            "fit_percent": self.fit_percent,
            "fit_percent_per_frame": self.fit_percent_per_frame,
            "beta": list(self.beta),
            "in_paper": self.in_paper,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FamilyFit:
        return cls(d["fit_percent"], d["fit_percent_per_frame"], tuple(d["beta"]), d["in_paper"])


@dataclasses.dataclass(frozen=True)
class FitTable:
    """``fit_table``'s result: the paper's curve-fit table (the CLI's ``fit-table --json``)."""

    data: str
    """The recording (or the label of the frame source)."""
    frames: int
    """Frames used."""
    samples: int
    """Pixels in the pooled fit."""
    stride: int
    """Every ``stride``-th pixel row and column was sampled."""
    families: dict[str, FamilyFit]
    """Family -> its fit %."""
    wall_s: float | None = None
    """Wall-clock time, seconds (set by ``results.run_results``, with ``max_frames``; else not written)."""
    max_frames: int | None = None
    """The ``max_frames`` it ran with (None: all); written only together with ``wall_s``."""
    produced_by: str | None = None
    """The command that produced it (set by ``results.run_results``; not written when None)."""
    mde_profile: str | None = None
    """Set when the recording was re-simulated with another depth model instead of read as stored
    (``fit-table --profile``): ``mde_variants.mde_label``, e.g. "harsh"; not written when None."""
    skipped: tuple[tuple[int, str], ...] = ()
    """(frame, "<field>: <reason>") of each frame that could not be read (not written when none)."""

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "data": self.data,
            "frames": self.frames,
            "samples": self.samples,
            "stride": self.stride,
            "families": {f: v.to_json() for f, v in self.families.items()},
        }
        if self.wall_s is not None:
            d.update(wall_s=self.wall_s, max_frames=self.max_frames)
        if self.produced_by is not None:
            d["produced_by"] = self.produced_by
        if self.mde_profile is not None:
            d["mde_profile"] = self.mde_profile
        if self.skipped:
            d.update(skipped_frames=len(self.skipped), skipped=skipped_json(self.skipped))
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> FitTable:
        return cls(
            d["data"],
            d["frames"],
            d["samples"],
            d["stride"],
            {f: FamilyFit.from_json(v) for f, v in d["families"].items()},
            d.get("wall_s"),
            d.get("max_frames"),
            d.get("produced_by"),
            d.get("mde_profile"),
            skipped_from_json(d.get("skipped", [])),
        )


def skipped_json(skipped: tuple[tuple[int, str], ...]) -> list[dict[str, Any]]:
    """The skipped frames as JSON: [{"frame": N, "reason": "<field>: <reason>"}, ...]."""
    return [{"frame": i, "reason": r} for i, r in skipped]


def skipped_from_json(items: list[dict[str, Any]]) -> tuple[tuple[int, str], ...]:
    """Inverse of ``skipped_json``."""
    return tuple((int(x["frame"]), str(x["reason"])) for x in items)
