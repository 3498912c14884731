"""The paper's evaluations on a recording: the trajectory table and the curve-fit table.

``evaluate_recording`` runs estimators and oracles over a recording in one pass of
``scoring.score_frames`` (the CLI's ``eval``, paper Table "traj_comparison"); ``fit_table`` reproduces
the paper's curve-fit table (the CLI's ``fit-table``); ``write_json`` stores a result's JSON. The
results are ``schema_recording.RecordingEvaluation`` and ``schema_recording.FitTable``; the metrics they score with
(keypoint error, task-space scene error, ``TaskRegion``, the oracles, fit percentage) are in ``metrics``.
"""

from __future__ import annotations

import json
import logging
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.regressors.registry import get_regressor
from ..io.outputs import write_atomic
from ..io.recording.bad_frames import BadFrames, good_frames
from ..presets import ORACLES
from .metrics import TaskRegion, fit_percent, masked_samples
from .parts import WORKSPACE, seg_parts
from .schema_recording import FamilyFit, FitTable, RecordingEvaluation, RecordingMethod
from .schema_scores import finite_or_none
from .scoring import score_frames
from .summary import method_breakdown

__all__ = ["DEFAULT_METHODS", "PAPER_FIT_FAMILIES", "evaluate_recording", "fit_table", "write_json"]

log = logging.getLogger(__name__)

PAPER_FIT_FAMILIES: tuple[str, ...] = ("gaussian", "log", "power", "rational", "linear", "poly2")
"""The six regressor families of the paper's curve-fit table, in its row order."""


# ------------------------------------------------------------------------------- recordings
DEFAULT_METHODS: tuple[str, ...] = ("kf", "lstm", "hybrid", "lsq", "affine")
"""Estimators ``evaluate_recording`` runs when none are named (the oracles are added to them)."""
MIN_FIT_GRID = 4
"""``fit_table`` samples at least this many pixel rows and columns per frame (``stride`` small enough)."""


def _open_for_eval(data: str | Path, *, need_gt: bool = True, source: Any | None = None):  # -> (Recording, robot, spec)
    from ..io.recording.reader import Recording, align_joint_order
    from ..robot.model import robot_with_keypoints

    rec = Recording.open(data) if source is None else source
    if not rec.meta.has_rel:
        raise ValueError(f"{data}: recording has no relative depth (needed to evaluate)")
    if need_gt and not rec.meta.has_gt:
        raise ValueError(f"{data}: recording has no ground-truth depth (needed to evaluate)")
    robot, spec = robot_with_keypoints(rec.meta.robot, rec.meta.keypoints_toml, recording=str(data))
    align_joint_order(rec, robot.actuated_joint_names, str(data))
    return rec, robot, spec


def _frame_range(data: str | Path, n: int, skip_frames: int, max_frames: int | None) -> range:
    if skip_frames < 0 or (max_frames is not None and max_frames <= 0):
        raise ValueError(f"skip_frames must be >= 0 and max_frames > 0, got {skip_frames}, {max_frames}")
    stop = n if max_frames is None else min(n, max_frames)
    if skip_frames and skip_frames >= stop:
        raise ValueError(f"{data}: skipping {skip_frames} frames leaves none of its {stop} frames to score")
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
    support_plane: Any | None = None,
    extra_methods: Mapping[str, Any] | None = None,
) -> RecordingEvaluation:
    """Keypoint and scene errors of each method over a recording (paper Table traj_comparison).

    Every estimator starts from ``reset()`` at frame 0 and steps through the frames in order; all
    methods share one pass over the frames (``scoring.score_frames``). Frames before ``skip_frames``
    are stepped but not scored (the warm-up of the online estimators). A frame that cannot be read is
    skipped alone (logged once: ``io.recording.bad_frames``): no method steps on it, it is not scored and
    not counted among the ``skip_frames``; the result lists it in ``skipped``.

    Args:
        data: recording folder (needs relative and GT depth).
        methods: estimator names for ``estimators.make_estimator`` (paper defaults) or presets of
            ``presets.METHODS`` (e.g. "kf_disparity_slow", "kf_disparity_surface").
        oracles: also score ``oracle_poly2`` and ``oracle_affine`` (see the ``metrics`` module docstring).
        region: task-space box of the scene error (default ``TaskRegion()``).
        max_frames: use only the first ``max_frames`` frames.
        skip_frames: unscored leading frames.
        progress: show a tqdm bar on stderr.
        support_plane: the ``observations.SupportPlane`` of the ``*_plane`` presets; default: the table
            of the recording's scenario (a simulator recording; a real one must declare it).
        source: frames to use instead of ``Recording.open(data)`` (same ``len``/``[i]``/``meta``),
            e.g. ``live.RelativeDepthSource`` adding model relative depth; ``data`` is then only a label.
        extra_methods: further named ``presets.MethodSpec`` that ``methods`` may name (``--config``).

    Returns:
        ``RecordingEvaluation``: per method the means (std) over the scored frames, None where a
        keypoint was never visible; its ``breakdown``: medians, the scene error in parts (robot, table,
        objects, room by the recording's segmentation, when it has one; inside / outside the keypoints'
        depth span; the workspace box) and the NIS (``summary.method_breakdown``).

    Raises:
        ValueError: no frame left to score (``skip_frames`` too large, or every frame unreadable).
    """
    from tqdm import tqdm

    from ..observe.sources import ObservationSources
    from ..presets import make_method, needs_anchor
    from ..sim.scenario import recording_support_plane

    region = TaskRegion() if region is None else region
    methods = list(dict.fromkeys(methods))
    for m in methods:
        if m in ORACLES:
            raise ValueError(f"{m!r} is an oracle; it is included unless oracles=False")
    made = {m: make_method(m, extra_methods) for m in methods}  # ValueError names an unknown method
    rec, robot, spec = _open_for_eval(data, source=source)
    observed = {obs_source for _, obs_source in made.values()}
    if support_plane is None and any("plane" in s for s in observed):
        support_plane = recording_support_plane(rec.meta.scenario_toml, source=str(data))
    observer = ObservationSources(
        robot, spec, observed, plane=support_plane, anchor=needs_anchor(methods, extra_methods)
    )
    frames = _frame_range(data, len(rec), skip_frames, max_frames)
    parts = seg_parts(rec.meta.seg_labels, robot.link_names) if rec.meta.has_seg else None
    bad = BadFrames(log)
    scores = score_frames(
        good_frames(rec, tqdm(frames, desc="eval", unit="frame", disable=not progress), bad),
        observer,
        made,
        num_keypoints=len(spec),
        oracles=ORACLES if oracles else None,
        region=region,
        skip_frames=skip_frames,
        seg_parts=parts,
        workspace=WORKSPACE,
    )
    if scores.scored_frames == 0:
        raise ValueError(
            f"{data}: no frame scored ({len(bad)} of {len(frames)} frames could not be read"
            + (f", {skip_frames} stepped but not scored" if skip_frames else "")
            + ")"
        )
    out_methods: dict[str, RecordingMethod] = {}
    for m, t in scores.methods.items():
        errs, s = t.keypoint_error_m, t.scene_error_m
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns -> NaN, reported as None
            kp_mean, kp_std = np.nanmean(errs, axis=0), np.nanstd(errs, axis=0)
            out_methods[m] = RecordingMethod(
                keypoint_error_m=tuple(finite_or_none(x) for x in kp_mean),
                keypoint_error_std_m=tuple(finite_or_none(x) for x in kp_std),
                keypoint_frames=tuple(int(x) for x in np.isfinite(errs).sum(axis=0)),
                scene_error_m=finite_or_none(float(np.nanmean(s))) if s.size else None,
                scene_error_std_m=finite_or_none(float(np.nanstd(s))) if s.size else None,
                scene_coverage=finite_or_none(float(np.mean(t.coverage))) if t.coverage.size else None,
                final_beta=t.final_beta,
                ms_per_frame=1000.0 * t.seconds / max(1, t.predicted_frames),
                breakdown=method_breakdown([t], [scores.region_pixels], std_over="frames"),
            )
    anchoring = None
    if observer.anchor is not None:
        from ..core.anchoring import AnchorTrack

        track = AnchorTrack.from_fits(observer.anchor_fits)
        anchoring = {**track.to_json(), "summary": track.summary()}
    return RecordingEvaluation(
        str(data),
        scores.frames,
        scores.scored_frames,
        tuple(k.name for k in spec),
        region,
        out_methods,
        WORKSPACE,
        anchoring,
        tuple(bad.items()),
    )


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
) -> FitTable:
    """The paper's curve-fit table: fit% = 100 R² of Z_gt predicted from r by each family.

    Samples are the region's pixels (``TaskRegion``) of every ``stride``-th row and column.
    ``fit_percent`` pools all frames into one fit, as the paper fits "data collected from our
    experiments" (a random subset of ``max_samples`` if more, drawn with ``seed``);
    ``fit_percent_per_frame`` is the mean over frames of a fit to each frame alone, which is what
    an online estimator faces, since the depth model's scale and shift change between frames.

    ``source``: a frame source used instead of opening ``data`` (e.g. ``live.RelativeDepthSource``
    with an ONNX model's relative depth).

    Returns:
        ``FitTable``: per family the pooled and per-frame fit % and the pooled fit's β.
    """
    from tqdm import tqdm

    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    for f in families:
        get_regressor(f)  # ValueError names an unknown family before any work
    region = TaskRegion() if region is None else region
    rec, _, _ = _open_for_eval(data, source=source)
    w, h = rec.meta.camera.width, rec.meta.camera.height
    cols, rows = -(-w // stride), -(-h // stride)  # ceil: what [::stride, ::stride] keeps
    if min(cols, rows) < MIN_FIT_GRID:  # checked before the work: one line, nothing written
        most = max(1, min(w, h) // MIN_FIT_GRID)
        raise ValueError(
            f"{data}: stride {stride} leaves {cols}x{rows} pixels of its {w}x{h} images "
            f"(at most stride {most} for {MIN_FIT_GRID}x{MIN_FIT_GRID})"
        )
    rels, gts = [], []
    per_frame: dict[str, list[float]] = {f: [] for f in families}
    frames = _frame_range(data, len(rec), 0, max_frames)
    bad = BadFrames(log)
    for frame in good_frames(rec, tqdm(frames, desc="fit-table", unit="frame", disable=not progress), bad):
        mask = region.mask(frame.camera, frame.depth_gt_m)
        r, z = masked_samples(
            frame.depth_rel[::stride, ::stride], frame.depth_gt_m[::stride, ::stride], mask[::stride, ::stride]
        )
        rels.append(r)
        gts.append(z)
        for f in families:
            per_frame[f].append(fit_percent(r, z, f)[0])
    if not rels:
        raise ValueError(f"{data}: none of its {len(frames)} frames could be read")
    r_all, z_all = np.concatenate(rels), np.concatenate(gts)
    if r_all.size > max_samples:
        keep = np.random.default_rng(seed).choice(r_all.size, size=max_samples, replace=False)
        r_all, z_all = r_all[keep], z_all[keep]
    table: dict[str, FamilyFit] = {}
    for f in families:
        pct, beta = fit_percent(r_all, z_all, f)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            pf = float(np.nanmean(per_frame[f])) if per_frame[f] else float("nan")
        table[f] = FamilyFit(
            finite_or_none(pct), finite_or_none(pf), tuple(finite_or_none(b) for b in beta), f in PAPER_FIT_FAMILIES
        )
    if all(t.fit_percent is None for t in table.values()):
        raise ValueError(
            f"{data}: {r_all.size} sampled pixels with ground truth inside the task region ({len(rels)} "
            f"frames, stride {stride}): too few to fit any family; a smaller stride or another region"
        )
    return FitTable(str(data), len(rels), int(r_all.size), stride, table, skipped=tuple(bad.items()))


def write_json(obj: dict[str, Any], path: str | Path) -> None:
    """Write a result's ``to_json()`` dict as JSON (strict: no NaN; indent 2; parent folders created),
    atomically (``io.outputs.write_atomic``): a failure leaves an older file as it was."""
    write_atomic(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")
