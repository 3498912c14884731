"""The benchmark page's tables beyond Table I: medians and tail, the scene error in parts, NIS/n.

Where it sits: called by ``report.markdown_report``; reads each method's ``breakdown``
(``schema_scores.ScoreBreakdown``). A result saved before the breakdown existed has none, and these
tables are then left out with a note. Method names start the rows unquoted, so that the rows of
Table I stay the only ones starting with a quoted name.
"""

from __future__ import annotations

from .parts import REGIONS
from .schema import BenchmarkResult
from .schema_scores import ErrorStats

__all__ = ["breakdown_lines", "parts_line"]

_LABELS = {
    "robot": "robot",
    "table": "table",
    "objects": "objects",
    "room": "room",
    "in_span": "in span",
    "out_of_span": "out of span",
    "workspace": "workspace",
}


def _cm(x: float | None, s: float | None = None) -> str:
    if x is None:
        return "–"
    return f"{100 * x:.1f}" if s is None else f"{100 * x:.1f} ± {100 * s:.1f}"


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _box(lo: tuple[float, ...], hi: tuple[float, ...]) -> str:
    return ", ".join(f"{a} in [{lo[i]:g}, {hi[i]:g}]" for i, a in enumerate("xyz"))


def breakdown_lines(result: BenchmarkResult, h: str = "##") -> list[str]:
    """Markdown of the three tables (``h``: their heading marks)."""
    rows = {m: v.breakdown for m, v in result.methods.items() if v.breakdown is not None}
    if not rows:
        return ["", "(This result was saved before medians, parts and NIS were scored: no breakdown.)"]
    meth = result.methods
    lines = [
        "",
        f"{h} Mean, median and tail of the scene error (cm)",
        "",
        "Table I's number is the **mean over trajectories of each trajectory's mean over its frames**. "
        "Beside it: the **median over trajectories** of those trajectory means, the **median and the 90th "
        "percentile of the per-frame errors** (every frame of every trajectory pooled), and the worst "
        "trajectory's mean. A mean far above both medians is a tail of a few bad frames or trajectories, "
        "not a typical error.",
        "",
        "| method | mean ± std over trajectories | median over trajectories | median over frames "
        "| 90th percentile of frames | worst trajectory |",
        "|---|---|---|---|---|---|",
    ]
    for m, b in rows.items():
        per = [x for x in meth[m].per_trajectory_scene_error_m if x is not None]
        s = b.scene
        lines.append(
            f"| {m} | {_cm(s.mean_m, s.std_m)} | {_cm(s.trajectory_median_m)} | {_cm(s.frame_median_m)} "
            f"| {_cm(s.frame_p90_m)} | {_cm(max(per) if per else None)} |"
        )
    first = next(iter(rows.values()))
    px = {r: first.regions[r].pixel_fraction for r in REGIONS if r in first.regions}
    task = first.scene.pixel_fraction
    inside = px.get("in_span")
    share = None if not task or inside is None else inside / task
    ws = result.config.workspace
    lines += [
        "",
        f"{h} Scene error by part (cm)",
        "",
        "Each cell: mean ± std over trajectories of each trajectory's mean over the frames where the part "
        "is in view (the averaging of Table I). *robot*, *table*, *objects* (the scenario's objects): the "
        "task region's pixels of that segmentation label, so they split Table I's scene error by what a "
        "pixel shows; *room* (floor, walls, ceiling, table legs): those labels' pixels over the **whole "
        "image**, all outside the task region (what extrapolating to the rest of the view costs); clutter "
        "outside the task region (e.g. a shelf) is in no part. *in span* / *out of span*: task-region pixels "
        "whose GT depth lies inside / outside [min, max] of the GT depth at the frame's visible keypoints. "
        "*workspace*: the box "
        + (f"{_box(ws.lower_base, ws.upper_base)} m" if ws is not None else "(not saved)")
        + " (the arm's reach in front of its base, `eval.parts.WORKSPACE`).",
        "",
        "Share of the image's pixels: "
        + ", ".join(f"{_LABELS[r]} {_pct(px.get(r))}" for r in ("robot", "table", "objects", "room"))
        + f"; task region {_pct(task)}, of which {_pct(share)} inside the keypoints' span; "
        f"workspace {_pct(px.get('workspace'))}.",
        "",
        "| method | task region (Table I) | " + " | ".join(_LABELS[r] for r in REGIONS) + " |",
        "|" + "---|" * (len(REGIONS) + 2),
    ]
    for m, b in rows.items():
        cells = [_cm(b.regions[r].mean_m, b.regions[r].std_m) if r in b.regions else "–" for r in REGIONS]
        lines.append(f"| {m} | {_cm(b.scene.mean_m, b.scene.std_m)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"{h} Filter consistency: NIS / n",
        "",
        "NIS = yᵀ S⁻¹ y of each frame's Kalman update over its n keypoints (in the filter's own measurement "
        "space: depth for `kf`/`hybrid`, disparity for the `kf_disparity*` presets), pooled over every "
        "update of every trajectory. A filter whose noise model is right has NIS ~ χ²_n: mean NIS/n = 1 "
        "and 95 % of the updates inside the central 95 % interval of χ²_n. Below 1: the filter assumes "
        "more noise than it sees (too cautious); above 1: less (overconfident). The hybrid's prior has "
        "already seen the frame's keypoints (the LSTM trains on them first), so its NIS is not a clean "
        "test. Estimators without an innovation covariance (the LSTM, the per-frame fits, the oracles) "
        "report none.",
        "",
        "| method | updates | mean n | mean NIS/n | median NIS/n | in central 95 % χ²_n band |",
        "|---|---|---|---|---|---|",
    ]
    for m, b in rows.items():
        if meth[m].oracle:
            continue
        n = b.nis
        if n is None:
            lines.append(f"| {m} | – | – | – (reports no NIS) | – | – |")
            continue
        f = "–" if n.mean_nis_per_dof is None else f"{n.mean_nis_per_dof:.3g}"
        md = "–" if n.median_nis_per_dof is None else f"{n.median_nis_per_dof:.3g}"
        lines.append(f"| {m} | {n.updates} | {n.mean_dof:.1f} | {f} | {md} | {_pct(n.in_band_fraction)} |")
    return lines


def parts_line(stats: ErrorStats, regions: dict[str, ErrorStats]) -> str:
    """One line of a method's scene error in parts, in cm (mean; median over frames in brackets)."""

    def cell(s: ErrorStats) -> str:
        return f"{_cm(s.mean_m)} ({_cm(s.frame_median_m)})"

    return (
        f"scene {cell(stats)}; "
        + ", ".join(f"{_LABELS[r]} {cell(regions[r])}" for r in REGIONS if r in regions)
        + " cm, mean (median over frames)"
    )
