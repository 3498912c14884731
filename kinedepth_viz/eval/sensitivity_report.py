"""The sensitivity study on the page: markdown tables, the figure ``sensitivity.png`` and summary bullets.

Where it sits: after ``sensitivity.run_sensitivity``; reads only its ``SensitivityResult``, so a saved
``sensitivity.json`` re-renders exactly (``results --reuse sensitivity``). Figures use matplotlib's Agg
backend (no display), imported when drawn.
"""

from __future__ import annotations

from pathlib import Path

from ..io.outputs import atomic_path
from .sensitivity import ORACLE, SensitivityResult, Sweep, SweepPoint, paired_margin

__all__ = ["FIGURE", "markdown_sensitivity", "summary_lines", "winners", "write_sensitivity_figure"]

FIGURE = "sensitivity.png"
"""The figure's file name in the figure folder."""


def _cm(x: float | None, s: float | None = None) -> str:
    if x is None:
        return "–"
    return f"{100 * x:.1f}" if s is None else f"{100 * x:.1f} ± {100 * s:.1f}"


def _mm(margin: tuple[float, float, int]) -> str:
    return f"{1000 * margin[0]:.1f} ± {1000 * margin[1]:.1f}"


def _clear(sweep: Sweep, methods: tuple[str, ...]) -> int:
    """Points of ``sweep`` whose winner is ahead of the runner-up by more than the std of the paired margin."""
    n = 0
    for p, w in zip(sweep.points, winners(sweep, methods)):
        second = _runner_up(p, methods, w)
        margin = None if w is None or second is None else paired_margin(p, w, second)
        n += margin is not None and margin[0] > margin[1]
    return n


def _value(sweep: Sweep, v: float) -> str:
    """A point's value as the tables print it: the amplitude in %, the flicker as a factor."""
    return f"{100 * v:g} %" if sweep.name == "spatial_bias" else f"{v:g}x"


def _title(sweep: Sweep, result: SensitivityResult) -> str:
    if sweep.name == "spatial_bias":
        return (
            f"spatial-bias amplitude `bias_field_amp` (flicker at the `{result.config.profile}` value; "
            f"`{result.config.profile}`: {_value(sweep, sweep.profile_value)})"
        )
    return f"flicker strength, x the `{result.config.profile}` flicker (spatial bias at the profile's value)"


def winners(sweep: Sweep, methods: tuple[str, ...]) -> list[str | None]:
    """Per point of ``sweep``, the method (not the oracle) of ``methods`` with the smallest mean scene error."""
    out = []
    for p in sweep.points:
        cands = [
            (p.methods[m].scene_error_m, m)
            for m in methods
            if m != ORACLE and m in p.methods and p.methods[m].scene_error_m is not None
        ]
        out.append(min(cands)[1] if cands else None)
    return out


def _runner_up(p: SweepPoint, methods: tuple[str, ...], best: str | None) -> str | None:
    cands = [
        (p.methods[m].scene_error_m, m)
        for m in methods
        if m not in (ORACLE, best) and m in p.methods and p.methods[m].scene_error_m is not None
    ]
    return min(cands)[1] if cands else None


def _where(sweep: Sweep, methods: tuple[str, ...]) -> str:
    """ "`affine` at 0-3 %, `kf` at 6-9 %": the runs of consecutive points each method wins."""
    runs: list[tuple[str | None, list[float]]] = []
    for p, w in zip(sweep.points, winners(sweep, methods)):
        if runs and runs[-1][0] == w:
            runs[-1][1].append(p.value)
        else:
            runs.append((w, [p.value]))
    parts = []
    for w, vals in runs:
        span = _value(sweep, vals[0]) if len(vals) == 1 else f"{_value(sweep, vals[0])} to {_value(sweep, vals[-1])}"
        parts.append(f"`{w}` at {span}" if w else f"nothing scored at {span}")
    return ", ".join(parts)


def markdown_sensitivity(
    result: SensitivityResult, *, figure_dir: str = ".", command: str | None = None, heading: str = "##"
) -> str:
    """The section: the choice of the keypoints-only preset, one table per sweep, where each method wins."""
    c, n = result.config, len(result.seeds)
    methods = result.methods
    lines = [
        f"{heading} Sensitivity study: scene error against the depth model's errors",
        "",
        f"Table I's scene error (mean ± std over **n = {n} trajectories**, seeds {result.seeds[0]}.."
        f"{result.seeds[-1]}, {c.frames} frames each at {c.width}x{c.height}, every frame scored; cm) as the "
        f"simulated depth model's spatial-bias amplitude and its flicker strength change around the "
        f"`{c.profile}` profile, one at a time. Every point runs the same trajectories, so a point's numbers "
        'are paired across methods; which fields each parameter sets: docs/simulator.md, "Sensitivity study".',
        "",
    ]
    if command:
        lines += ["```", command, "```", ""]
    at = next((p for s in result.sweeps for p in s.points if p.at_profile), None)
    cands = [m for m in (at.methods if at else {}) if m not in methods]
    if result.best_keypoints and at is not None:
        ranked = sorted(
            (at.methods[m].scene_error_m, m)
            for m in [result.best_keypoints, *cands]
            if at.methods[m].scene_error_m is not None
        )
        lines += [
            f"The best keypoints-only preset, **`{result.best_keypoints}`**, was chosen at the `{c.profile}` "
            f"profile's own point of this run among {len(ranked)} presets that observe only the keypoints and "
            "know nothing the paper's method does not ("
            + ", ".join(f"`{m}` {_cm(e)}" for e, m in ranked)
            + " cm), and then run at every point.",
            "",
        ]
    for sweep in result.sweeps:
        wins = winners(sweep, methods)
        lines += [
            f"{heading}# Sweep: {_title(sweep, result)}",
            "",
            "| value | " + " | ".join(f"`{m}`" for m in methods) + " | best | ahead of the 2nd by (paired) |",
            "|---|" + "---|" * (len(methods) + 2),
        ]
        for p, w in zip(sweep.points, wins):
            cells = [_value(sweep, p.value) + (" (profile)" if p.at_profile else "")]
            for m in methods:
                s = p.methods.get(m)
                text = "–" if s is None else _cm(s.scene_error_m, s.scene_error_std_m)
                cells.append(f"**{text}**" if m == w else text)
            second = _runner_up(p, methods, w)
            margin = None if w is None or second is None else paired_margin(p, w, second)
            cells += ["–" if w is None else f"`{w}`", "–" if margin is None else f"{_mm(margin)} mm vs `{second}`"]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", f"Where each method wins (smallest mean, oracle aside): {_where(sweep, methods)}.", ""]
    lines += [
        '"ahead of the 2nd by": mean ± std over the trajectories of the runner-up\'s scene error minus the '
        "winner's on the same trajectory, mm; a margin smaller than its std is not a clear win. "
        f"`{ORACLE}` fits each frame's own ground truth: a bound, not a method.",
        "",
        f"Wall time: {result.wall_s:.0f} s ({c.workers} worker process(es), {result.machine.cpus} CPU cores).",
        "",
        f"![sensitivity]({figure_dir.rstrip('/')}/{FIGURE})",
        "",
    ]
    return "\n".join(lines)


def summary_lines(result: SensitivityResult) -> list[str]:
    """One bullet per sweep for the page's summary: who wins where."""
    return [
        f"- Sensitivity, {'spatial-bias amplitude' if s.name == 'spatial_bias' else 'flicker strength'} "
        f"(n = {len(result.seeds)} trajectories per point): smallest mean scene error {_where(s, result.methods)}; "
        f"ahead of the runner-up by more than the paired margin's std at {_clear(s, result.methods)} of "
        f"{len(s.points)} points."
        for s in result.sweeps
    ]


def write_sensitivity_figure(result: SensitivityResult, out_dir: str | Path) -> Path:
    """``sensitivity.png``: scene error against each swept parameter, one panel per sweep, mean ± std over the
    trajectories; the winner of each point ringed, the profile's value dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    colors = {m: f"C{i}" for i, m in enumerate(result.methods)}
    fig, axes = plt.subplots(1, len(result.sweeps), figsize=(6 * len(result.sweeps), 4.6), squeeze=False)
    for ax, sweep in zip(axes[0], result.sweeps):
        scale = 100.0 if sweep.name == "spatial_bias" else 1.0
        xs = [scale * p.value for p in sweep.points]
        for m in result.methods:
            y = [p.methods[m].scene_error_m if m in p.methods else None for p in sweep.points]
            e = [p.methods[m].scene_error_std_m if m in p.methods else None for p in sweep.points]
            pts = [(x, 100 * a, 100 * (b or 0.0)) for x, a, b in zip(xs, y, e) if a is not None]
            if not pts:
                continue
            ax.errorbar(
                [q[0] for q in pts],
                [q[1] for q in pts],
                yerr=[q[2] for q in pts],
                label=m,
                marker="o",
                markersize=4,
                capsize=3,
                color=colors[m],
                linestyle="--" if m == ORACLE else "-",
                linewidth=1.2 if m == ORACLE else 1.6,
            )
        for x, p, w in zip(xs, sweep.points, winners(sweep, result.methods)):
            if w is not None:
                ax.scatter(
                    [x],
                    [100 * p.methods[w].scene_error_m],
                    s=170,
                    facecolors="none",
                    edgecolors="k",
                    linewidths=1.4,
                    zorder=5,
                )
        ax.axvline(scale * sweep.profile_value, color="0.5", linestyle=":", linewidth=1.2)
        ax.set(
            xlabel="bias_field_amp (% of disparity)"
            if sweep.name == "spatial_bias"
            else f"flicker strength (x the {result.config.profile} profile's)",
            ylabel="scene error (cm)",
            yscale="log",
            title=("spatial-bias amplitude" if sweep.name == "spatial_bias" else "flicker strength")
            + f": n = {len(result.seeds)}, ringed = best",
        )
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:.1g}"[0] in "1235" else ""))
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / FIGURE
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
