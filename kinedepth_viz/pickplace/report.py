"""Markdown of a pick-and-place result (the paper's Table II): success per method and configuration.

Where it sits: after ``pickplace.run.run_pick_place``; reads only its ``schema.PickPlaceResult``, so a saved
``pickplace.json`` can be re-rendered without re-running the trials (``PickPlaceResult.from_json``). ``results.write_results_page``
puts this section into ``docs/results.md``.

A method name is an estimator (or a ``presets.METHODS`` preset, or ``oracle``) with an optional
suffix that selects how the end of the approach and the placing are done (``VARIANTS``); the table
groups the rows by suffix so that every estimator is compared under the same controller.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from .schema import PickPlaceResult, TrialResult

__all__ = [
    "BASELINES",
    "TARGET_LOW",
    "TARGET_MARGIN",
    "TARGET_SUCCESS",
    "VARIANTS",
    "baseline_rates",
    "best_by_variant",
    "markdown_pickplace",
    "stage_lines",
    "target_lines",
]

VARIANTS: dict[str, str] = {
    "": "**paper loop (Cartesian)**: goal and end-effector state both lifted to 3D through the regressor "
    "(paper eqs. compute_goal and state), LQR + differential IK to the grasp and to the cup",
    "table": "**image-space grasp**: the final descent aligns the FK gripper pixel with the marker pixel; height "
    "from the known table plane; the cup goal still through the regressor",
    "image": "**image-space grasp, regressor height**: as `+table`, but the grasp height from the regressor's depth "
    "difference between marker and hand",
    "tablecup": "**image-space grasp and place**: `+table`, and the cup axis from its silhouette on the known table "
    "plane, the release height from the known cup model",
    "imagecup": "**image-space grasp (regressor height) and place**: `+image` with the placing of `+tablecup`",
}
"""Method-name suffix ('' = none) -> what the controller does with it."""

TARGET_SUCCESS = 0.9
"""Issue 12's target: the best keypoints-only method of the paper loop succeeds in at least 90 % of the trials,"""
TARGET_LOW = 0.8
"""with the lower end of its Wilson 95 % interval at least this,"""
TARGET_MARGIN = 0.2
"""and at least this far above per-frame ``affine`` in the same loop (the depth is what makes it succeed)."""


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f} %"


def _ci(ci: tuple[float, float] | None) -> str:
    """A Wilson 95 % interval in percent, e.g. "(40–89)"."""
    return "" if ci is None else f"({100 * ci[0]:.0f}–{100 * ci[1]:.0f})"


def _pct_ci(rate: float | None, ci: tuple[float, float] | None) -> str:
    """A rate with its Wilson 95 % interval, e.g. "70 % (40–89)"."""
    return "–" if rate is None or ci is None else f"{_pct(rate)} {_ci(ci)}"


def _mm(x: float | None) -> str:
    return "–" if x is None else f"{x:.1f}"


def _split(name: str) -> tuple[str, str]:
    base, _, variant = name.partition("+")
    return base, variant


def _median_of(per_trial: tuple[TrialResult, ...], key: str) -> float | None:
    vals = [getattr(r, key) for r in per_trial if getattr(r, key) is not None]
    return float(np.median(vals)) if vals else None


def _failures(per_trial: tuple[TrialResult, ...]) -> str:
    counts = Counter(r.reason for r in per_trial if not r.success)
    return ", ".join(f"{reason} {n}" for reason, n in sorted(counts.items()))


BASELINES: tuple[str, ...] = ("lsq", "affine")
"""The per-frame baselines, reported beside the best method of each variant."""


def best_by_variant(result: PickPlaceResult) -> dict[str, tuple[str, float]]:
    """Suffix -> (method, success rate) of the best estimator run with that suffix: neither the oracle nor a
    per-frame baseline of ``BASELINES`` (those are what it is compared with)."""
    best: dict[str, tuple[str, float]] = {}
    for name, m in result.methods.items():
        base, variant = _split(name)
        if base == "oracle" or base in BASELINES:
            continue
        if variant not in best or m.success_rate > best[variant][1]:
            best[variant] = (name, m.success_rate)
    return best


def baseline_rates(result: PickPlaceResult, variant: str) -> dict[str, float]:
    """Method name -> success rate of the per-frame baselines run with suffix ``variant`` ('' = none)."""
    return {
        n: m.success_rate for n, m in result.methods.items() if _split(n)[1] == variant and _split(n)[0] in BASELINES
    }


def markdown_pickplace(result: PickPlaceResult, *, command: str | None = None, heading: str = "##") -> str:
    """The pick-and-place section: one table row per method, grouped by controller variant."""
    meth, trials = result.methods, result.trials
    lines = [f"{heading} Table II: closed-loop marker pick-and-place", ""]
    lines += [
        f"{trials} placements per method (seed {result.seed}; configurations cycle easy / intermediate / hard, "
        "hard = marker near the camera or diagonal to it), the same placements and the same simulated depth-model "
        f"noise for every method. Wall time **{result.wall_s:.0f} s** for "
        f"{trials * len(meth)} trials. Success = grasp (the closed fingers enclose the marker: lateral, vertical, "
        "yaw and along-axis tolerances from its size) **and** place (released above the cup's opening, the marker "
        "inside the inner radius). One trial is worth "
        f"{100 / trials:.0f} %; every rate has its Wilson 95 % interval in brackets. Criteria and controller: [pickplace.md](pickplace.md).",
        "",
    ]
    if command:
        lines += ["```", command, "```", ""]
    lines += [
        "*Marker goal error*: distance of the estimated 3D grasp goal (the marker, from its pixel and the "
        "regressor's depth) to the true marker at the grasp; *state error*: the per-trial median distance of "
        "the regressor-based end-effector state x̂ (paper eq. state) to the true TCP (the `+table*` final "
        "approach and placing use the FK TCP instead). Both are the regressor's depth error made visible; "
        "the grasp's vertical window is 15 mm (5.5 mm below to 9.5 mm above the marker axis).",
        "",
    ]
    head = [
        "method",
        "success",
        "easy",
        "intermediate",
        "hard",
        "grasp",
        "place \\| grasp",
        "median lateral grasp error (mm)",
        "median release error (mm)",
        "median marker goal error (mm)",
        "median state error (mm)",
        "failures",
    ]
    variants = list(dict.fromkeys(_split(n)[1] for n in meth))
    for variant in variants:
        names = [n for n in meth if _split(n)[1] == variant]
        lines += [f"{VARIANTS.get(variant, f'`+{variant}`')}:", ""]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for n in names:
            m = meth[n]
            by = m.by_config
            row = [
                f"`{n}`",
                f"**{_pct(m.success_rate)}** {_ci(m.interval())}",
                *(_pct_ci(by.get(c), m.interval(c)) for c in ("easy", "intermediate", "hard")),
                _pct(m.grasp_rate),
                _pct(m.place_rate_given_grasp),
                _mm(m.median_grasp_lateral_error_mm),
                _mm(m.median_release_error_mm),
                _mm(_median_of(m.per_trial, "marker_goal_error_mm")),
                _mm(_median_of(m.per_trial, "state_error_mm_median")),
                _failures(m.per_trial),
            ]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    lines += stage_lines(result)
    lines += [
        f"{heading}# Target (paper loop: best method >= {100 * TARGET_SUCCESS:.0f} %, the lower end of its 95 % "
        f"interval >= {100 * TARGET_LOW:.0f} %, >= {100 * TARGET_MARGIN:.0f} points above `affine`)",
        "",
    ]
    lines += target_lines(result)
    return "\n".join(lines) + "\n"


STAGES: tuple[str, ...] = ("render", "depth_model", "keypoints", "estimator", "goals_state", "control")
"""The loop's stages as ``episode.StageClock`` books them."""


def stage_lines(result: PickPlaceResult) -> list[str]:
    """Where a trial's time goes, per method: mean seconds per trial of each stage (trials that recorded it)."""
    head = ["method", "s / trial", *STAGES]
    rows = []
    for name, m in result.methods.items():
        rec = [t for t in m.per_trial if t.stage_s]
        if not rec:
            continue
        mean = {k: float(np.mean([t.stage_s.get(k, 0.0) for t in rec])) for k in STAGES}
        wall = float(np.mean([t.wall_s for t in rec]))
        rows.append("| " + " | ".join([f"`{name}`", f"{wall:.1f}", *(f"{mean[k]:.2f}" for k in STAGES)]) + " |")
    if not rows:
        return []
    intro = "Where a trial's time goes (mean seconds per trial; the rest of `s / trial` is setup and the checks):"
    return [intro, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head), *rows, ""]


def target_lines(result: PickPlaceResult) -> list[str]:
    """The verdict bullets: the paper loop against the target; the suffixed variants as ablations (they use
    the known table or cup model, so they are never the headline)."""
    out = []
    for variant, (name, rate) in best_by_variant(result).items():
        m = result.methods[name]
        lo, hi = m.interval()
        baselines = baseline_rates(result, variant)
        cell = f"best `{name}` **{_pct(rate)}** (95 % interval {100 * lo:.0f}–{100 * hi:.0f} %)"
        if variant:
            extra = ", ".join(f"`{n}` {_pct(r)}" for n, r in baselines.items())
            out.append(f"- ablation `+{variant}`: {cell}" + (f"; per-frame baselines {extra}" if extra else ""))
            continue
        affine = baselines.get("affine")
        checks = [rate >= TARGET_SUCCESS, lo >= TARGET_LOW]
        margin = ""
        if affine is not None:
            checks.append(rate - affine >= TARGET_MARGIN - 1e-9)
            margin = f", {100 * (rate - affine):+.0f} points against `affine` ({_pct(affine)})"
        verdict = "met" if all(checks) and affine is not None else "not met"
        out.append(f"- paper loop: {cell}{margin} -> {verdict}")
    return out
