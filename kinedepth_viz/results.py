"""The results page ``docs/results.md``: Table I, the curve-fit table and Table II, from one command.

Where it sits: on top of ``eval.benchmark`` (Table I), ``eval.recording_eval.fit_table`` (regressor
families on the bundled recording) and ``pickplace`` (Table II); beside them Table I and the curve-fit
table with the ``harsh`` depth model (``benchmark_harsh``, ``fit_harsh``: ``eval.profile_report``) and
the sensitivity study (``sensitivity``: ``eval.sensitivity``). ``run_results`` runs them, saves
each result as JSON beside the figures (``docs/results/``) and writes the page; ``reuse`` re-renders a
part from its saved JSON (``from_json`` of its result type) instead of re-running it (e.g. after a
change to the page's wording). ``make results`` calls it through ``kinedepth-viz results``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the CLI imports this module to build its parser: the result types load when used
    from .eval.schema import BenchmarkResult
    from .eval.schema_recording import FitTable
    from .eval.sensitivity import SensitivityConfig, SensitivityResult
    from .pickplace.schema import PickPlaceResult

    Part = BenchmarkResult | FitTable | PickPlaceResult | SensitivityResult
    """The result of one part of the page."""

from .pickplace.config import DEFAULT_METHODS as DEFAULT_PICK_METHODS

__all__ = ["PARTS", "RESULTS_PICKPLACE_METHODS", "markdown_fit_table", "run_results", "write_results_page"]

PARTS: tuple[str, ...] = ("benchmark", "fit", "pickplace", "benchmark_harsh", "fit_harsh", "sensitivity")
"""The page's parts, each saved as ``<part>.json`` in the figure folder (``benchmark.json`` etc.)."""

_JSON = {
    "benchmark": "benchmark.json",
    "fit": "fit_table.json",
    "pickplace": "pickplace.json",
    "benchmark_harsh": "benchmark_harsh.json",
    "fit_harsh": "fit_table_harsh.json",
    "sensitivity": "sensitivity.json",
}

RESULTS_PICKPLACE_METHODS: tuple[str, ...] = DEFAULT_PICK_METHODS
"""Table II's rows (``pickplace.config.DEFAULT_METHODS``), all in the paper's loop. The ``+table`` / ``+tablecup``
ablations (they use the known table and cup model) are run by ``pick-place`` on request (docs/pickplace.md)."""


def markdown_fit_table(result: FitTable, *, command: str | None = None, heading: str = "##") -> str:
    """The curve-fit section: fit % = 100 R² per regressor family, pooled and per frame."""
    lines = [
        f"{heading} Curve-fit table: regressor families",
        "",
        f"`{result.data}`, {result.frames} frames, task-region pixels of every {result.stride}-th row "
        f"and column ({result.samples} samples pooled). Fit % = 100 R² of the GT depth predicted from the "
        "relative depth; *pooled*: one fit to all frames (as the paper fits its collected data), *per frame*: "
        "the mean of one fit per frame (what an online estimator faces).",
        "",
    ]
    if command:
        lines += ["```", command, "```", ""]
    lines += ["| family | in paper | fit % pooled | fit % per frame |", "|---|---|---|---|"]
    for name, f in sorted(result.families.items(), key=lambda kv: -(kv[1].fit_percent or -1e9)):
        cells = [f"`{name}`", "yes" if f.in_paper else "no"]
        cells += ["–" if x is None else f"{x:.1f}" for x in (f.fit_percent, f.fit_percent_per_frame)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _summary(parts: dict[str, Part]) -> list[str]:
    """Bullets computed from the results: who is best, against which bound and baseline."""
    from .eval.report import EXTRA_ASSUMPTIONS, best_method
    from .pickplace.report import target_lines

    out = []
    if "benchmark" in parts:
        bench = parts["benchmark"]
        err = {m: v.scene_error_m for m, v in bench.methods.items() if v.scene_error_m is not None}
        bests = dict.fromkeys([best_method(bench), best_method(bench, exclude=set(EXTRA_ASSUMPTIONS))])
        for best in (b for b in bests if b is not None and "oracle_poly2" in err):
            why = f" ({EXTRA_ASSUMPTIONS[best]})" if best in EXTRA_ASSUMPTIONS else " (keypoints only, as the paper)"
            line = (
                f"- Table I, scene error: `{best}`{why} {100 * err[best]:.2f} cm, "
                f"{err[best] / err['oracle_poly2']:.3f}x the poly2 oracle ({100 * err['oracle_poly2']:.2f} cm)"
            )
            if "affine" in err:
                line += f", {100 * (1 - err[best] / err['affine']):.0f} % below per-frame affine ({100 * err['affine']:.2f} cm)"
            out.append(line + ".")
        paper = [m for m in ("kf", "lstm", "hybrid") if m in err]
        if paper and "affine" in err:
            pb = min(paper, key=err.get)
            verb = "loses to" if err[pb] > err["affine"] else "beats"
            out.append(
                f"- The paper's best variant, `{pb}` ({100 * err[pb]:.1f} cm), {verb} per-frame affine "
                f"alignment ({100 * err['affine']:.1f} cm) over the scene."
            )
    if "fit" in parts:
        fam = {k: v.fit_percent for k, v in parts["fit"].families.items() if v.fit_percent is not None}
        if fam:
            top = max(fam, key=fam.get)
            out.append(
                f"- Curve fit: best family `{top}` {fam[top]:.1f} %"
                + (f", poly2 {fam['poly2']:.1f} %" if "poly2" in fam and top != "poly2" else "")
                + "."
            )
    if "sensitivity" in parts:
        from .eval.sensitivity_report import summary_lines

        out += summary_lines(parts["sensitivity"])
    if "pickplace" in parts:
        out += [f"- Table II, {line[2:]}" for line in target_lines(parts["pickplace"])]
    return out


def write_results_page(
    parts: dict[str, Part],
    markdown: str | Path,
    figure_dir: str | Path,
    *,
    commands: dict[str, str] | None = None,
    command: str | None = None,
) -> Path:
    """Write the results page from the parts' results (any subset of ``PARTS``) and return its path."""
    from .eval.report import markdown_report
    from .io.outputs import write_atomic
    from .pickplace.report import markdown_pickplace

    md = Path(markdown)
    commands = commands or {}
    rel = os.path.relpath(Path(figure_dir).resolve(), md.resolve().parent)
    walls = {k: v.wall_s for k, v in parts.items() if v.wall_s is not None}
    lines = [
        "# Results in simulation",
        "",
        "Every number on this page was produced by one command on the machine named below; nothing here is "
        "edited by hand. The simulator and its depth-model error are the defaults (`kinedepth_viz/sim/`); "
        "they were never tuned to these numbers.",
    ]
    produced = list(dict.fromkeys(v.produced_by for v in parts.values() if v.produced_by))
    if produced:
        lines += ["", "Produced by:", "", "```", *produced, "```"]
    if command and command not in produced:
        lines += ["", f"Page written from the saved results by `{command}`."]
    if "benchmark" in parts:
        mach = parts["benchmark"].machine
        lines += ["", f"Machine: {mach.cpus} CPU cores, no GPU ({mach.platform}, Python {mach.python})."]
    if walls:
        lines += [
            "",
            "Wall time: "
            + ", ".join(f"{k} {_duration(v)}" for k, v in walls.items())
            + f"; total {_duration(sum(walls.values()))}.",
        ]
    lines += ["", "## Summary", "", *_summary(parts)]
    body = []
    if "benchmark" in parts:
        body.append(markdown_report(parts["benchmark"], figure_dir=rel, command=commands.get("benchmark"), level=2))
    if "fit" in parts:
        body.append(markdown_fit_table(parts["fit"], command=commands.get("fit")))
    if "benchmark_harsh" in parts or "fit_harsh" in parts:
        from .eval.profile_report import markdown_profiles

        body.append(
            markdown_profiles(
                parts.get("benchmark"),
                parts.get("benchmark_harsh"),
                parts.get("fit"),
                parts.get("fit_harsh"),
                commands=commands,
            )
        )
    if "sensitivity" in parts:
        from .eval.sensitivity_report import markdown_sensitivity

        body.append(markdown_sensitivity(parts["sensitivity"], figure_dir=rel, command=commands.get("sensitivity")))
    if "pickplace" in parts:
        body.append(markdown_pickplace(parts["pickplace"], command=commands.get("pickplace")))
    write_atomic(md, "\n".join(lines) + "\n\n" + "\n".join(body))
    return md


def _commands(parts: dict[str, Part], fig: Path) -> dict[str, str]:
    """The stand-alone command that reproduces each part's saved result (from its own config)."""
    out = {}
    if "benchmark" in parts:
        c = parts["benchmark"].config
        out["benchmark"] = (
            f"kinedepth-viz benchmark --trajectories {c.trajectories} --frames {c.frames} "
            f"--seed {c.seed} --workers {c.workers} --out {fig}"
        )
    if "fit" in parts:
        f = parts["fit"]
        frames = f" --frames {f.max_frames}" if f.max_frames else ""
        out["fit"] = f"kinedepth-viz fit-table --data {f.data}{frames} --json {fig / _JSON['fit']}"
    if "benchmark_harsh" in parts:
        c = parts["benchmark_harsh"].config
        out["benchmark_harsh"] = (
            f"kinedepth-viz benchmark --profile {c.mde_profile} --trajectories {c.trajectories} "
            f"--frames {c.frames} --seed {c.seed} --workers {c.workers} --out {fig / 'harsh'}"
        )
    if "fit_harsh" in parts:
        f = parts["fit_harsh"]
        frames = f" --frames {f.max_frames}" if f.max_frames else ""
        out["fit_harsh"] = (
            f"kinedepth-viz fit-table --data {f.data} --profile {f.mde_profile}{frames} "
            f"--json {fig / _JSON['fit_harsh']}"
        )
    if "sensitivity" in parts:
        s = parts["sensitivity"].config
        out["sensitivity"] = (
            f"kinedepth-viz results --parts sensitivity --sens-trajectories {s.trajectories} "
            f"--sens-frames {s.frames} --seed {s.seed} --workers {s.workers} "
            f"--sens-bias {' '.join(f'{v:g}' for v in s.bias_amplitudes)} "
            f"--sens-flicker {' '.join(f'{v:g}' for v in s.flicker_factors)} --figures {fig}"
        )
    if "pickplace" in parts:
        p = parts["pickplace"]
        workers = 1 if p.workers is None else p.workers
        out["pickplace"] = (
            f"kinedepth-viz pick-place --trials {p.trials} --seed {p.seed} "
            f"--workers {workers} --method {' '.join(p.methods)} "
            f"--json {fig / _JSON['pickplace']}"
        )
    return out


def results_files(
    markdown: str | Path, figure_dir: str | Path, *, parts: Collection[str] = PARTS, reuse: Collection[str] = ()
) -> tuple[list[tuple[str, Path]], list[Path]]:
    """What ``run_results`` writes and reads, to check before it runs (``io.outputs``): ([(its argument,
    "markdown" or "figure_dir", file) written], [saved JSON of the reused parts, read])."""
    from .eval.report import FIGURES
    from .eval.sensitivity_report import FIGURE

    fig = Path(figure_dir)
    wanted = [p for p in PARTS if p in parts or p in reuse]
    written = [("markdown", Path(markdown))] + [("figure_dir", fig / _JSON[p]) for p in wanted if p not in reuse]
    written += [("figure_dir", fig / f) for f in FIGURES] if "benchmark" in wanted else []
    written += [("figure_dir", fig / FIGURE)] if "sensitivity" in wanted else []
    return written, [fig / _JSON[p] for p in wanted if p in reuse]


def run_results(
    markdown: str | Path = "docs/results.md",
    figure_dir: str | Path = "docs/results",
    *,
    trajectories: int = 25,
    frames: int = 90,
    trials: int = 100,
    seed: int = 0,
    workers: int = 1,
    executor: Any = None,
    fit_data: str | Path = "demo_data/panda_random",
    fit_frames: int | None = 60,
    pickplace_methods: Sequence[str] = RESULTS_PICKPLACE_METHODS,
    benchmark_methods: Sequence[str] | None = None,
    reuse: Collection[str] = (),
    progress: bool = True,
    command: str | None = None,
    parts: Collection[str] = PARTS,
    harsh_trajectories: int = 8,
    harsh_frames: int = 60,
    sensitivity: SensitivityConfig | None = None,
) -> dict[str, Any]:
    """Run (or, for the parts in ``reuse``, load) every part of ``parts`` and ``reuse``, save its JSON and
    write the page.

    ``benchmark_harsh`` is Table I with the ``harsh`` depth model (``harsh_trajectories`` x ``harsh_frames``,
    ``benchmark_methods``); ``fit_harsh`` the curve-fit table of ``fit_data`` re-simulated with it;
    ``sensitivity`` the study of ``eval.sensitivity`` (default ``SensitivityConfig(seed=seed,
    workers=workers)``: 8 trajectories x 60 frames per point). ``executor`` (``eval.parallel.Executor``:
    process, dask or a scheduler address) runs Table I, Table II and the sensitivity; the results do not
    depend on it.

    Returns:
        {"markdown": path, "figures": folder, "parts": {part: its ``BenchmarkResult``, ``FitTable``,
        ``PickPlaceResult`` or ``SensitivityResult``}}.

    Raises:
        ValueError: an unknown part in ``parts`` or ``reuse``; FileNotFoundError: a reused part has no saved JSON.
    """
    from .eval.benchmark import run_benchmark
    from .eval.mde_variants import resimulated_recording
    from .eval.recording_eval import fit_table, write_json
    from .eval.report import write_figures
    from .eval.schema import BenchmarkResult
    from .eval.schema_recording import FitTable
    from .eval.sensitivity import SensitivityConfig, SensitivityResult, run_sensitivity
    from .eval.sensitivity_report import write_sensitivity_figure
    from .pickplace.run import run_pick_place
    from .pickplace.schema import PickPlaceResult

    for what, names in (("reuse", reuse), ("parts", parts)):
        unknown = set(names) - set(PARTS)
        if unknown:
            raise ValueError(f"unknown part(s) {sorted(unknown)} in {what}; valid: {', '.join(PARTS)}")
    wanted = [p for p in PARTS if p in parts or p in reuse]
    if sensitivity is None and "sensitivity" in wanted and "sensitivity" not in reuse:
        sensitivity = SensitivityConfig(seed=seed, workers=workers)
    fig = Path(figure_dir)
    missing = [str(fig / _JSON[p]) for p in wanted if p in reuse and not (fig / _JSON[p]).is_file()]
    if missing:  # before any long run starts
        raise FileNotFoundError(f"no saved result to reuse: {', '.join(missing)}; run those parts without --reuse")
    fig.mkdir(parents=True, exist_ok=True)
    # refused before any long run: a recording its stored scenario does not reproduce
    harsh_source = (
        resimulated_recording(fit_data, "harsh", max_frames=fit_frames)
        if "fit_harsh" in wanted and "fit_harsh" not in reuse
        else None
    )

    kinds = {
        "benchmark": BenchmarkResult,
        "fit": FitTable,
        "pickplace": PickPlaceResult,
        "benchmark_harsh": BenchmarkResult,
        "fit_harsh": FitTable,
        "sensitivity": SensitivityResult,
    }
    done: dict[str, Part] = {}
    for part in wanted:
        path = fig / _JSON[part]
        if part in reuse:
            done[part] = kinds[part].from_json(json.loads(path.read_text()))
            if part == "benchmark":
                write_figures(done[part], fig)  # the figures are a rendering of the JSON too
            elif part == "sensitivity":
                write_sensitivity_figure(done[part], fig)
            continue
        res: Part
        if part in ("benchmark", "benchmark_harsh"):
            harsh = part == "benchmark_harsh"
            res = run_benchmark(
                benchmark_methods,
                trajectories=harsh_trajectories if harsh else trajectories,
                seed=seed,
                frames=harsh_frames if harsh else frames,
                workers=workers,
                executor=executor,
                progress=progress,
                mde_profile="harsh" if harsh else None,
            )
            if not harsh:
                write_figures(res, fig)
        elif part in ("fit", "fit_harsh"):
            t0 = time.perf_counter()
            harsh = part == "fit_harsh"
            res = fit_table(fit_data, max_frames=fit_frames, progress=progress, source=harsh_source if harsh else None)
            res = dataclasses.replace(
                res,
                wall_s=round(time.perf_counter() - t0, 1),
                max_frames=fit_frames,
                mde_profile="harsh" if harsh else None,
            )
        elif part == "sensitivity":
            res = run_sensitivity(sensitivity, progress=progress, executor=executor)
            write_sensitivity_figure(res, fig)
        else:
            res = run_pick_place(
                trials=trials,
                seed=seed,
                methods=pickplace_methods,
                workers=workers,
                executor=executor,
                progress=progress,
            )
            res = dataclasses.replace(res, workers=workers)
        if command:
            res = dataclasses.replace(res, produced_by=command)
        write_json(res.to_json(), path)
        done[part] = res
    md = write_results_page(done, markdown, fig, commands=_commands(done, fig), command=command)
    return {"markdown": md, "figures": fig, "parts": done}
