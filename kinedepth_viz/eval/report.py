"""Reports of a benchmark result: a markdown page (the paper's Table I, targets, ablation) and PNG figures.

Where it sits: after ``benchmark.run_benchmark``; reads only its ``schema.BenchmarkResult``, so a saved
``benchmark.json`` can be re-plotted (``BenchmarkResult.from_json``). Figures (matplotlib, Agg backend, no display needed):

- ``scene_error_over_time.png``: scene error per frame, mean over trajectories, per method;
- ``ee_depth.png``: the paper's trajectory figure: depth of the end effector (the ``hand``
  keypoint) over time in the first trajectory, ground truth (GT depth image at γ^hand) against
  each method's estimate (its metric depth map at γ^hand, i.e. the regressor applied to r there);
- ``rel_vs_depth.png``: the correlation figure: relative depth r against GT depth for task-region
  pixels of one frame, the keypoint (and robot-surface) observations, and each method's curve;
- ``scene_error_bars.png``: mean ± std scene error per method.

After Table I the page has the tables of ``report_parts``: the scene error's medians and tail, the scene
error by part (robot, table, objects, room; inside / outside the keypoints' depth span; the workspace)
and the Kalman filters' NIS/n against its χ² band.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..io.outputs import atomic_path, write_atomic
from ..presets import METHODS, PAPER_METHODS
from .report_parts import breakdown_lines
from .schema import BenchmarkResult

__all__ = [
    "ABLATION",
    "EXTRA_ASSUMPTIONS",
    "FIGURES",
    "best_method",
    "figure_methods",
    "markdown_report",
    "report_paths",
    "write_figures",
    "write_report",
]

ABLATION: tuple[tuple[str, str], ...] = (
    ("paper KF (reference)", "kf"),
    ("Σt 0.5 I -> 1e-5 I (memory over frames)", "kf_slow"),
    ("regressor poly2 -> inverse_affine (disparity KF)", "kf_disparity"),
    ("inverse_affine + Σt 1e-5 I", "kf_disparity_slow"),
    ("robot-surface pixels, per-frame poly2 LSQ", "lsq_surface"),
    ("robot-surface pixels, per-frame disparity scale+shift", "affine_surface"),
    ("robot-surface pixels + poly2 KF, Σt 1e-5 I", "kf_surface"),
    ("robot-surface pixels + disparity KF, Σt 1e-5 I", "kf_disparity_surface"),
    ("disparity KF, calibrated relative noise + innovation gate + jump test", "kf_disparity_gated"),
    ("disparity KF, Σt 1e-6 I + common scale walk", "kf_disparity_scale"),
    ("... + prior on the shift b tuned to the simulated MDE (seeds 100..105)", "kf_disparity_prior"),
    ("support-plane pixels instead of keypoints (known table plane), disparity KF", "kf_disparity_plane"),
    ("keypoints + support-plane pixels, disparity KF", "kf_disparity_kp_plane"),
)
"""(change, method) rows of the ablation table, each against the paper's KF."""

FIGURES = ("scene_error_over_time.png", "ee_depth.png", "rel_vs_depth.png", "scene_error_bars.png")
"""The figures ``write_figures`` writes, in its order."""


def _cm(x: float | None, s: float | None = None) -> str:
    if x is None:
        return "–"
    return f"{100 * x:.1f}" if s is None else f"{100 * x:.1f} ± {100 * s:.1f}"


EXTRA_ASSUMPTIONS: dict[str, str] = {
    "kf_disparity_prior": "its shift prior is fitted to the simulated depth model",
    **{name: "assumes the known table plane" for name, spec in METHODS.items() if "plane" in spec.observation},
}
"""Presets that know more than the paper's method (robot keypoints, kinematics, calibrated camera): why. Every
preset observing the support plane (``MethodSpec.observation`` ``plane`` or ``keypoints+plane``: the
``*_plane*`` presets, their anchored and fused versions) assumes the known table plane."""


def best_method(result: BenchmarkResult, *, exclude: frozenset[str] | set[str] = frozenset()) -> str | None:
    """The non-oracle method with the smallest mean scene error (``exclude``: names to leave out)."""
    cands = [
        (v.scene_error_m, m)
        for m, v in result.methods.items()
        if not v.oracle and v.scene_error_m is not None and m not in exclude
    ]
    return min(cands)[1] if cands else None


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def _scene_error(result: BenchmarkResult, method: str) -> float | None:
    """The method's mean scene error; None if it was not run or never scored."""
    m = result.methods.get(method)
    return None if m is None else m.scene_error_m


ORACLE_RATIO_TARGET = 1.2
"""Table I target (the test-bed issue): the best method's scene error at most this times the poly2 oracle's."""
AFFINE_RATIO_TARGET = 0.8
"""... and at most this times per-frame ``affine``'s."""


def target_lines(result: BenchmarkResult) -> list[str]:
    """The issue's accuracy targets, for the best method and for the best one not fitted to the simulator."""
    meth = result.methods
    o = _scene_error(result, "oracle_poly2")
    a = _scene_error(result, "affine")
    lines: list[str] = []
    seen: set[str] = set()
    for label, best in (
        ("Best estimator", best_method(result)),
        (
            "Best estimator that knows only what the paper's method knows",
            best_method(result, exclude=set(EXTRA_ASSUMPTIONS)),
        ),
    ):
        if best is None or best in seen:
            continue
        seen.add(best)
        e = meth[best].scene_error_m
        r_o, r_a = _ratio(e, o), _ratio(e, a)
        why = f" ({EXTRA_ASSUMPTIONS[best]})" if best in EXTRA_ASSUMPTIONS else ""
        lines += [f"{label}: `{best}`{why}, scene error {_cm(e)} cm.", ""]
        if r_o is not None:
            lines.append(
                f"- within {ORACLE_RATIO_TARGET:g}x of `oracle_poly2` ({_cm(o)} cm): ratio **{r_o:.2f}** -> "
                f"{'met' if r_o <= ORACLE_RATIO_TARGET else 'not met'}"
            )
        if r_a is not None:
            lines.append(
                f"- at most {AFFINE_RATIO_TARGET:g}x `affine` ({_cm(a)} cm): ratio **{r_a:.2f}** "
                f"({100 * (1 - r_a):.0f} % below) -> {'met' if r_a <= AFFINE_RATIO_TARGET else 'not met'}"
            )
        lines.append("")
    paper = [m for m in PAPER_METHODS if _scene_error(result, m) is not None]
    if paper:
        pb = min(paper, key=lambda m: meth[m].scene_error_m)
        lines.append(
            f"Best paper variant: `{pb}`, {_cm(meth[pb].scene_error_m)} cm "
            f"({_ratio(meth[pb].scene_error_m, o) or float('nan'):.2f}x oracle_poly2)."
        )
    return lines


def markdown_report(
    result: BenchmarkResult, *, figure_dir: str = ".", command: str | None = None, level: int = 1
) -> str:
    """The markdown page of a benchmark result (figure links relative to ``figure_dir``).

    ``level`` is the heading level of its title (2 when it is a section of ``docs/results.md``).
    """
    cfg, meth, names = result.config, result.methods, result.keypoint_names
    mach = result.machine
    h = "#" * (level + 1)
    lines = ["#" * level + " Table I: keypoint and scene depth error (simulated)", ""]
    lines += [
        f"{cfg.trajectories} random trajectories of the default scenario"
        f"{'' if cfg.mde_profile is None else f' with the `{cfg.mde_profile}` depth-model profile'}"
        f"{'' if not cfg.mde_overrides else ' and ' + ', '.join(f'`{k}` = {v:g}' for k, v in cfg.mde_overrides.items())}"
        f"{'' if not cfg.events else ', with the scene events ' + ', '.join(f'`{e}`' for e in cfg.events)}"
        f" (seeds {cfg.seed}.."
        f"{cfg.seed + cfg.trajectories - 1}), {cfg.frames} frames each at {cfg.width}x{cfg.height}, "
        f"every frame scored. Each number: mean ± std **across trajectories** of the trajectory's mean over "
        "its frames, in **cm**. Keypoint error γ^i: |Ẑ - Z_gt| at the keypoint pixel where it is visible; "
        "scene error: mean |Ẑ - Z_gt| over the task-space region (table, objects, robot). Oracles fit each "
        "frame's own ground truth (bounds, not methods).",
        "",
        f"Machine: {mach.cpus} CPU cores, no GPU ({mach.platform}, Python {mach.python}); "
        f"{cfg.workers} worker process(es); wall time **{result.wall_s:.0f} s** "
        f"({result.wall_s / 60:.1f} min) for the whole table.",
        "",
    ]
    if command:
        lines += ["```", command, "```", ""]
    head = ["method"] + [f"γ^{i + 1} {n}" for i, n in enumerate(names)] + ["scene", "ms/frame"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, v in meth.items():
        row = [f"`{m}`"] + [_cm(a, s) for a, s in zip(v.keypoint_error_m, v.keypoint_error_std_m)]
        row += [f"**{_cm(v.scene_error_m, v.scene_error_std_m)}**", f"{v.ms_per_frame:.1f}"]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Methods:", ""]
    lines += [f"- `{m}`: {v.description}" for m, v in meth.items()]
    lines += breakdown_lines(result, h)
    lines += ["", f"{h} Targets", "", *target_lines(result)]
    rows = [(c, m) for c, m in ABLATION if m in meth]
    if rows and "kf" in meth:
        ref = meth["kf"].scene_error_m
        o = _scene_error(result, "oracle_poly2")
        a = _scene_error(result, "affine")
        lines += [
            "",
            f"{h} What each change does (scene error, cm)",
            "",
            "| change | method | scene | vs paper KF | / oracle_poly2 | / affine |",
            "|---|---|---|---|---|---|",
        ]
        for change, m in rows:
            e = meth[m].scene_error_m
            cells = [change, f"`{m}`", _cm(e, meth[m].scene_error_std_m)]
            cells.append("–" if e is None or ref is None else f"{100 * (e - ref):+.1f}")
            cells += ["–" if _ratio(e, x) is None else f"{_ratio(e, x):.2f}" for x in (o, a)]
            lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        f"{h} Notes",
        "",
        "- The wall time is the whole run (simulation, rendering, every method, scoring) and depends on "
        "what else the machine runs; ms/frame is the estimator step plus the metric-depth map only "
        "(not the observation: the robot-surface ray cast of the `*_surface` methods is extra).",
        "- The improved presets' Σt and Σo were chosen on seeds 100..105, not on the seeds of this table.",
        "- `kf_disparity_prior`'s shift prior is fitted to this simulator's depth model: a real depth "
        "model needs its own calibration of b. What else was tried for the disparity KF, and why it did "
        "not help: [disparity_kf_options.md](disparity_kf_options.md).",
        "- Keypoint errors are scored at the M keypoints for every method, including those that "
        "observe robot-surface pixels instead.",
        "- `kf_disparity_plane` / `kf_disparity_kp_plane` assume more than the paper: the robot stands on a "
        "visible flat plane z = `table.top_z` over the table's rectangle, whose pixels then have a known depth "
        "(ray / plane intersection with the calibrated camera). They observe a much wider depth range than the "
        "arm, so the scene error drops, but one global regressor cannot fit both the table and the arm: their "
        "keypoint errors are about twice those of the keypoint-only filters. Use them for scene depth, the "
        "keypoint filters for depth at the arm.",
    ]
    lines += ["", f"{h} Figures", ""]
    for f in FIGURES:
        lines += [f"![{f[:-4]}]({figure_dir.rstrip('/')}/{f})", ""]
    return "\n".join(lines) + "\n"


def _style(m: str) -> dict[str, Any]:
    if m.startswith("oracle"):
        return {"linestyle": "--", "linewidth": 1.2}
    if m in PAPER_METHODS:
        return {"linewidth": 1.8}
    return {"linewidth": 1.0, "alpha": 0.85}


def figure_methods(result: BenchmarkResult) -> list[str]:
    """The curves worth drawing: the paper's variants, per-frame affine, the best method, the best one that
    knows only what the paper's method knows, and the poly2 oracle (every method gets a bar)."""
    picks = [
        *PAPER_METHODS,
        "affine",
        best_method(result),
        best_method(result, exclude=set(EXTRA_ASSUMPTIONS)),
        "oracle_poly2",
    ]
    return [m for m in dict.fromkeys(picks) if m is not None and m in result.methods]


def write_figures(result: BenchmarkResult, out_dir: str | Path, *, methods: Sequence[str] | None = None) -> list[Path]:
    """Write the four PNG figures into ``out_dir``; ``methods`` limits the curves (default:
    ``figure_methods``); the bar chart has every method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = [m for m in (methods or figure_methods(result)) if m in result.methods]
    tr = result.traces
    paths = []

    fig, ax = plt.subplots(figsize=(9, 4.5))
    for m in names:
        y = np.array(tr.scene_error_m[m], dtype=float)
        ax.plot(np.arange(len(y)), 100 * y, label=m, **_style(m))
    ax.set(
        xlabel="frame",
        ylabel="scene error (cm)",
        yscale="log",
        title=f"Scene error per frame, mean over {result.config.trajectories} trajectories",
    )
    ax.legend(fontsize=7, ncol=3)
    paths.append(_save(fig, out / FIGURES[0]))

    kn = result.keypoint_names
    j = kn.index("hand") if "hand" in kn else len(kn) - 1
    gt = np.array([np.nan if r[j] is None else r[j] for r in tr.keypoint_gt_m], dtype=float)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(gt, color="k", linewidth=2.5, label="ground truth")
    for m in names:
        y = np.array([np.nan if r[j] is None else r[j] for r in tr.keypoint_pred_m[m]], dtype=float)
        ax.plot(y, label=m, **_style(m))
    ax.set(
        xlabel="frame",
        ylabel=f"depth of keypoint '{kn[j]}' (m)",
        title=f"End-effector depth, trajectory seed {tr.seed}",
    )
    lo, hi = np.nanmin(gt) if np.isfinite(gt).any() else 0.5, np.nanmax(gt) if np.isfinite(gt).any() else 2.0
    ax.set_ylim(lo - 0.3, hi + 0.3)
    ax.legend(fontsize=7, ncol=3)
    paths.append(_save(fig, out / FIGURES[1]))

    paths.append(_correlation_figure(result, names, out / FIGURES[2], plt))

    fig, ax = plt.subplots(figsize=(9, 4.5))
    every = list(result.methods)
    means = [100 * (result.methods[m].scene_error_m or np.nan) for m in every]
    stds = [100 * (result.methods[m].scene_error_std_m or 0.0) for m in every]
    ax.bar(
        range(len(every)), means, yerr=stds, capsize=3, color=["0.6" if m.startswith("oracle") else "C0" for m in every]
    )
    ax.set_xticks(range(len(every)), every, rotation=40, ha="right", fontsize=8)
    ax.set(ylabel="scene error (cm)", yscale="log", title="Scene error, mean ± std across trajectories")
    paths.append(_save(fig, out / FIGURES[3]))
    return paths


def _correlation_figure(result: BenchmarkResult, names: list[str], path: Path, plt) -> Path:
    from ..core.regressors.registry import get_regressor

    c = result.correlation
    fig, ax = plt.subplots(figsize=(7, 5))
    if c is not None:
        ax.scatter(c.rel, c.depth_gt_m, s=2, color="0.7", label="task-region pixels (GT)")
        if c.surface_rel:
            ax.scatter(c.surface_rel, c.surface_depth_m, s=4, color="C2", label="robot-surface samples")
        ax.scatter(c.keypoint_rel, c.keypoint_depth_m, s=40, color="C3", marker="x", label="keypoints o^i")
        rel = np.asarray(c.rel, dtype=float)
        if rel.size:
            r = np.linspace(np.percentile(rel, 0.5), np.percentile(rel, 99.5), 200)
            for m in names:
                b = c.betas.get(m)
                if b is None:
                    continue
                with np.errstate(all="ignore"):
                    z = get_regressor(b.family).apply(r, np.asarray(b.beta, dtype=float))
                ax.plot(r, z, label=m, **_style(m))
            gt = np.asarray(c.depth_gt_m, dtype=float)
            ax.set_ylim(0.0, 1.3 * float(np.nanmax(gt)) if gt.size else 3.0)
        ax.set_title(f"Relative vs true depth, seed {result.traces.seed}, frame {c.frame}")
    ax.set(xlabel="relative depth r (disparity-like)", ylabel="metric depth (m)")
    ax.legend(fontsize=6, ncol=2)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def report_paths(out_dir: str | Path, markdown: str | Path | None = None) -> dict[str, Path]:
    """What ``write_report`` writes: {"json", "markdown", <figure name>: path} (to check them beforehand)."""
    out = Path(out_dir)
    paths = {
        "json": out / "benchmark.json",
        "markdown": Path(markdown) if markdown is not None else out / "benchmark.md",
    }
    return paths | {f[:-4]: out / f for f in FIGURES}


def write_report(
    result: BenchmarkResult, out_dir: str | Path, *, markdown: str | Path | None = None, command: str | None = None
) -> dict[str, Path]:
    """Write ``benchmark.json``, the figures and the markdown page, each atomically (``io.outputs``).

    Args:
        result: ``run_benchmark``'s result.
        out_dir: folder of the JSON and the PNGs.
        markdown: the markdown file (default ``out_dir/benchmark.md``); its figure links are relative.
        command: the command line, quoted in the page.

    Returns:
        ``report_paths(out_dir, markdown)``.
    """
    from .recording_eval import write_json

    paths = report_paths(out_dir, markdown)
    out, md = Path(out_dir), paths["markdown"]
    write_json(result.to_json(), paths["json"])
    write_figures(result, out)
    rel = os.path.relpath(out.resolve(), md.resolve().parent)
    write_atomic(md, markdown_report(result, figure_dir=rel, command=command))
    return paths
