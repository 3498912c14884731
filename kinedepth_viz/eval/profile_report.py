"""Table I and the curve-fit table side by side for the two depth-model profiles (``calibrated``, ``harsh``).

Where it sits: after ``benchmark.run_benchmark(mde_profile="harsh")`` and ``recording_eval.fit_table`` on a
re-simulated recording (``mde_variants.resimulated_recording``); ``results`` puts the section on the page
from the parts ``benchmark``/``benchmark_harsh`` and ``fit``/``fit_harsh``. Reads only saved results.
"""

from __future__ import annotations

import math

from .schema import BenchmarkResult
from .schema_recording import FitTable

__all__ = ["markdown_profiles"]


def _cm(x: float | None, s: float | None = None) -> str:
    if x is None:
        return "–"
    return f"{100 * x:.1f}" if s is None else f"{100 * x:.1f} ± {100 * s:.1f}"


def _mean_keypoint(errors: tuple[float | None, ...]) -> float | None:
    vals = [e for e in errors if e is not None and math.isfinite(e)]
    return sum(vals) / len(vals) if vals else None


def _sizes(b: BenchmarkResult) -> str:
    c = b.config
    return f"n = {c.trajectories} trajectories x {c.frames} frames"


def _profile(b: BenchmarkResult) -> str:
    return b.config.mde_profile or "calibrated (default)"


def _table_one(cal: BenchmarkResult | None, harsh: BenchmarkResult) -> list[str]:
    cols = [r for r in (cal, harsh) if r is not None]
    lines = [
        "Scene error and the mean over the keypoints of the keypoint error, mean ± std over trajectories, cm "
        "(each profile's own run: " + "; ".join(f"`{_profile(r)}` {_sizes(r)}" for r in cols) + ").",
        "",
    ]
    head = ["method"]
    for r in cols:
        head += [f"`{_profile(r).split()[0]}` scene", f"`{_profile(r).split()[0]}` keypoints"]
    if cal is not None:
        head.append("harsh / calibrated scene")
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    names = list(dict.fromkeys([*(cal.methods if cal else {}), *harsh.methods]))
    for m in names:
        cells = [f"`{m}`"]
        for r in cols:
            v = r.methods.get(m)
            cells += (
                ["–", "–"]
                if v is None
                else [_cm(v.scene_error_m, v.scene_error_std_m), _cm(_mean_keypoint(v.keypoint_error_m))]
            )
        if cal is not None:
            a, b = cal.methods.get(m), harsh.methods.get(m)
            ok = a is not None and b is not None and a.scene_error_m and b.scene_error_m is not None
            cells.append(f"{b.scene_error_m / a.scene_error_m:.2f}" if ok else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _fit(fit: FitTable | None, harsh: FitTable) -> list[str]:
    cols = [f for f in (fit, harsh) if f is not None]
    label = {id(f): (f"`{f.mde_profile}`, re-simulated" if f.mde_profile else "as stored") for f in cols}
    lines = [
        "Fit % = 100 R² per regressor family on the task region (pooled / per frame): "
        + "; ".join(f"{label[id(f)]}: `{f.data}`, {f.frames} frames" for f in cols)
        + ".",
        "",
    ]
    head = ["family", "in paper"] + [f"{label[id(f)]} pooled / per frame" for f in cols]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, fam in sorted(harsh.families.items(), key=lambda kv: -(kv[1].fit_percent or -1e9)):
        cells = [f"`{name}`", "yes" if fam.in_paper else "no"]
        for f in cols:
            g = f.families.get(name)
            cells.append(
                "–"
                if g is None
                else " / ".join("–" if x is None else f"{x:.1f}" for x in (g.fit_percent, g.fit_percent_per_frame))
            )
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def markdown_profiles(
    bench: BenchmarkResult | None,
    bench_harsh: BenchmarkResult | None,
    fit: FitTable | None,
    fit_harsh: FitTable | None,
    *,
    commands: dict[str, str] | None = None,
    heading: str = "##",
) -> str:
    """The section "both profiles": Table I's scene and keypoint error, then the curve-fit table, each with a
    column per profile (a harsh part missing: that table is left out)."""
    commands = commands or {}
    lines = [
        f"{heading} Both depth-model profiles: `calibrated` and `harsh`",
        "",
        "`harsh` is the depth model before its calibration (a 9 % low-frequency field that drifts "
        "regardless of the scene, no flicker; docs/simulator.md), kept as a stress test. Same scene, "
        "methods and scoring as above; only the depth model differs.",
        "",
    ]
    if bench_harsh is not None:
        lines += [f"{heading}# Table I, both profiles", ""]
        if commands.get("benchmark_harsh"):
            lines += ["```", commands["benchmark_harsh"], "```", ""]
        lines += [*_table_one(bench, bench_harsh), ""]
    if fit_harsh is not None:
        lines += [f"{heading}# Curve-fit table, both profiles", ""]
        if commands.get("fit_harsh"):
            lines += ["```", commands["fit_harsh"], "```", ""]
        lines += [*_fit(fit, fit_harsh), ""]
    return "\n".join(lines)
