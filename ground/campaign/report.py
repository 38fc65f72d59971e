"""The campaign's markdown report and figures, from its results rows alone.

``report.md``: the case count and results, then per axis a table of its values (cases,
successes, success rate, RMSE p10/p50/p90/max over the cases that flew to the end), figures
``rmse_<axis>.png`` and ``success_<axis>.png`` (matplotlib, PNG) per axis with more than one
value, and ``heatmap.png`` (success rate and median RMSE) over the first two such axes.
A success is a flight that completed within its limits (``Result.COMPLETED``); the cases
that flew to the end are those and the ``degraded`` ones (outside a limit); RMSE is the summary's RMSE against the clipped reference; the safety set's
worst case over the cases (min quad separation, min cable tension, max tilt) beside it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import cast

import numpy as np
from matplotlib.figure import Figure

from ground.flight_result import Result

RMSE_COLUMNS = ("rmse_clipped_m", "rmse_m")  # the first present is the report's RMSE
SAFETY_COLUMNS = (  # (flattened summary column, worst case, format)
    ("safety_min_quad_separation_m", min, ".3f"),
    ("safety_min_cable_tension_n", min, ".3f"),
    ("safety_max_tilt_deg", max, ".1f"),
)
FIG_DPI = 110
FLEW_TO_END = (Result.COMPLETED, Result.DEGRADED)  # the RMSE statistics' cases


def success(row: dict) -> bool:
    return row.get("result") == Result.COMPLETED


def rmse_column(rows: list[dict]) -> str:
    for name in RMSE_COLUMNS:
        if any(r.get(name) is not None for r in rows):
            return name
    return RMSE_COLUMNS[0]


def _label(value) -> str:
    if value is None:
        return "(base)"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _axis_values(rows: list[dict], axis: str) -> list:
    """The axis's values in first-seen order."""
    return list(dict.fromkeys(r.get(f"axis.{axis}") for r in rows))


def _rmse_values(rows: list[dict], column: str) -> np.ndarray:
    vals = [r.get(column) for r in rows if r.get("result") in FLEW_TO_END]
    return np.array([v for v in vals if v is not None and math.isfinite(v)], float)


def _pct(values: np.ndarray, q: float) -> str:
    return f"{np.percentile(values, q):.4f}" if values.size else "n/a"


def _worst(rows: list[dict], column: str, worst, spec: str) -> str:
    vals = [r.get(column) for r in rows]
    vals = [v for v in vals if isinstance(v, int | float) and math.isfinite(v)]
    return format(worst(vals), spec) if vals else "n/a"


def axis_table(rows: list[dict], axis: str, column: str) -> list[str]:
    lines = [
        f"| {axis} | cases | successes | success rate | RMSE p10 (m) | p50 | p90 | max "
        "| min quad separation (m) | min cable tension (N) | max tilt (deg) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for value in _axis_values(rows, axis):
        sel = [r for r in rows if r.get(f"axis.{axis}") == value]
        ok = sum(success(r) for r in sel)
        rmse = _rmse_values(sel, column)
        lines.append(
            f"| {_label(value)} | {len(sel)} | {ok} | {ok / len(sel):.0%} | {_pct(rmse, 10)} "
            f"| {_pct(rmse, 50)} | {_pct(rmse, 90)} | "
            f"{f'{rmse.max():.4f}' if rmse.size else 'n/a'} | "
            + " | ".join(_worst(sel, c, worst, spec) for c, worst, spec in SAFETY_COLUMNS)
            + " |"
        )
    return lines


def _numeric(values: list) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def axis_figures(rows: list[dict], axis: str, column: str, out: Path) -> list[Path]:
    """RMSE (every completed case, and the median) and success rate against one axis."""
    values = _axis_values(rows, axis)
    numeric = _numeric(values)
    xs = values if numeric else list(range(len(values)))
    paths = []
    fig = Figure(figsize=(6.0, 3.6))
    ax = fig.subplots()
    medians = []
    for x, value in zip(xs, values, strict=True):
        rmse = _rmse_values([r for r in rows if r.get(f"axis.{axis}") == value], column)
        ax.scatter(np.full(rmse.size, x, float), rmse, s=14, color="tab:blue", alpha=0.6)
        medians.append(np.median(rmse) if rmse.size else np.nan)
    ax.plot(xs, medians, "o-", color="tab:red", label="median")
    finite = np.asarray(medians, float)[np.isfinite(medians)]
    if finite.size and finite.min() > 0:
        ax.set_yscale("log")
    ax.set_ylabel(f"{column} (m)")
    ax.set_title(f"RMSE against {axis} (completed flights)")
    _x_axis(ax, axis, xs, values, numeric)
    ax.legend()
    fig.tight_layout()
    paths.append(out / f"rmse_{_slug(axis)}.png")
    fig.savefig(paths[-1], dpi=FIG_DPI)

    fig = Figure(figsize=(6.0, 3.6))
    ax = fig.subplots()
    rates = [np.mean([success(r) for r in rows if r.get(f"axis.{axis}") == v]) for v in values]
    if numeric:
        ax.plot(xs, rates, "o-")
    else:
        ax.bar(xs, rates)
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"Success rate against {axis}")
    _x_axis(ax, axis, xs, values, numeric)
    fig.tight_layout()
    paths.append(out / f"success_{_slug(axis)}.png")
    fig.savefig(paths[-1], dpi=FIG_DPI)
    return paths


def _x_axis(ax, axis, xs, values, numeric) -> None:
    ax.set_xlabel(axis)
    if not numeric:
        ax.set_xticks(xs, [_label(v) for v in values], rotation=20)


def heatmap(rows: list[dict], axes: tuple[str, str], column: str, out: Path) -> Path:
    """Success rate and median RMSE over two axes (cells: all cases with those two values)."""
    a, b = axes
    va, vb = _axis_values(rows, a), _axis_values(rows, b)
    rate = np.full((len(vb), len(va)), np.nan)
    med = np.full((len(vb), len(va)), np.nan)
    for i, y in enumerate(vb):
        for j, x in enumerate(va):
            sel = [r for r in rows if r.get(f"axis.{a}") == x and r.get(f"axis.{b}") == y]
            if sel:
                rate[i, j] = np.mean([success(r) for r in sel])
                rmse = _rmse_values(sel, column)
                med[i, j] = np.median(rmse) if rmse.size else np.nan
    fig = Figure(figsize=(11.0, 4.2))
    panels: tuple[tuple[np.ndarray, str, str, tuple[float | None, float | None]], ...] = (
        (rate, "success rate", "RdYlGn", (0.0, 1.0)),
        (med, f"median {column} (m)", "viridis", (None, None)),
    )
    for k, (data, title, cmap, (lo, hi)) in enumerate(panels):
        ax = fig.add_subplot(1, 2, k + 1)
        im = ax.imshow(data, cmap=cmap, aspect="auto", origin="lower", vmin=lo, vmax=hi)
        fig.colorbar(im, ax=ax)
        for i in range(len(vb)):
            for j in range(len(va)):
                if np.isfinite(data[i, j]):
                    dark = cmap == "viridis" and cast(float, im.norm(data[i, j])) < 0.5
                    ax.text(
                        j, i, f"{data[i, j]:.2g}", ha="center", va="center", fontsize=8,
                        color="white" if dark else "black",
                    )  # fmt: skip
        ax.set_xticks(range(len(va)), [_label(v) for v in va], rotation=20)
        ax.set_yticks(range(len(vb)), [_label(v) for v in vb])
        ax.set_xlabel(a)
        ax.set_ylabel(b)
        ax.set_title(title)
    fig.tight_layout()
    path = out / "heatmap.png"
    fig.savefig(path, dpi=FIG_DPI)
    return path


def _slug(axis: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in axis).strip("_")


def write_report(
    rows: list[dict],
    axis_names: tuple[str, ...],
    title: str,
    out: Path,
    throughput: str | None = None,
) -> Path:
    """``out/report.md`` and its figures; the report's path. ``throughput``: this run's cases
    per hour and share of time flying (a sentence), None when it flew nothing."""
    out.mkdir(parents=True, exist_ok=True)
    column = rmse_column(rows)
    results: dict[str, int] = {}
    for r in rows:
        results[r.get("result") or "?"] = results.get(r.get("result") or "?", 0) + 1
    doc = [
        f"# Campaign {title}",
        "",
        f"{len(rows)} cases: "
        + ", ".join(f"{n} {k}" for k, n in sorted(results.items()))
        + f"; {sum(success(r) for r in rows)} successes. RMSE column: `{column}` "
        "(flights that flew to the end: completed or degraded). Rows: `results.parquet` / `results.csv`.",
        "",
    ]
    if throughput:
        doc += [f"Throughput of the last run: {throughput}.", ""]
    varied = [a for a in axis_names if len(_axis_values(rows, a)) > 1]
    figures: list[Path] = []
    for axis in axis_names:
        doc += [f"## {axis}", "", *axis_table(rows, axis, column), ""]
        if axis in varied:
            paths = axis_figures(rows, axis, column, out)
            figures += paths
            doc += [f"![{p.stem}]({p.name})" for p in paths] + [""]
    if len(varied) >= 2:
        path = heatmap(rows, (varied[0], varied[1]), column, out)
        doc += [f"## {varied[0]} x {varied[1]}", "", f"![heatmap]({path.name})", ""]
    failed = [r for r in rows if not success(r)]
    if failed:
        doc += [
            "## Cases that did not succeed",
            "",
            "| case | axes | result | reason |",
            "|---|---|---|---|",
        ]
        for r in failed:
            axes = ", ".join(f"{a}={_label(r.get(f'axis.{a}'))}" for a in axis_names)
            why = r.get("reason") or r.get("limit") or ""
            reason = str(why).replace("|", "/")
            result = r.get("result")
            if r.get("broke"):
                result = f"{result} ({r['broke']})"
            doc.append(f"| `{r['case_id']}` | {axes} | {result} | {reason} |")
        doc.append("")
    path = out / "report.md"
    path.write_text("\n".join(doc))
    return path
