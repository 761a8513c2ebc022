"""The plots of a sweep and its index page.

- `plots/vs_<axis>.png`: for each axis, each metric against it, one line per controller
  (the mean over the other axes and the seeds; the band spans their min to max).
- `plots/heatmap_<metric>__<axis1>__<axis2>.png`: for each pair of numeric axes, the
  metric's mean in each cell, one panel per controller ("never": a run of the cell never
  reacquired the target after an occlusion; blank: no successful run).
- `index.md`: the sweep's counts, the plots and the table.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from fan_sim.plot.common import (
    DEFAULT_METRICS,
    PlotError,
    color_for,
    label,
    new_figure,
    save,
    slug,
)
from fan_sim.sweep.spec import SEED_PATH

PLOTS_DIR = "plots"
INDEX = "index.md"
CONTROLLER_AXIS = "servo.kind"
MAX_INDEX_ROWS = 1000


def plot_sweep(sweep_dir: Path, runs: bool | None = None) -> list[Path]:
    """Write the sweep's plots and index.md from results.parquet; return the files."""
    import pandas as pd

    from fan_sim.sweep.engine import load_manifest
    from fan_sim.sweep.table import PARQUET, ResultsTable

    manifest = load_manifest(sweep_dir)
    results = ResultsTable.from_manifest(sweep_dir, manifest)
    if not results.records:
        raise PlotError(f"{sweep_dir}: no point has finished yet (results.jsonl is empty)")
    results.write()  # from the journal: the table as this fan's version flattens it
    table = pd.read_parquet(sweep_dir / PARQUET)
    listed = manifest.get("axes", [])
    axes = [a for a in (listed if isinstance(listed, list) else [])
            if isinstance(a, str) and a in table.columns]
    options = _plot_options(manifest)
    metrics = [m for m in (options.get("metrics") or DEFAULT_METRICS)
               if m in table.columns and _numeric(table[m]).notna().any()]
    ok = table[table["status"] == "ok"]
    written: list[Path] = []
    plots = sweep_dir / PLOTS_DIR
    for axis in axes:
        if axis != SEED_PATH and ok[axis].nunique() >= 2 and metrics:
            written.append(_metrics_vs_axis(ok, axis, metrics, plots, manifest))
    numeric = [a for a in axes if a != SEED_PATH and _is_numeric_axis(ok, a)]
    for a, b in itertools.combinations(numeric, 2):
        for metric in options.get("heatmap", ["reacquired_after_max_s", "tracking_error_mean_m"]):
            if metric in table.columns:
                written.append(_heatmap(ok, a, b, metric, plots, manifest))
    run_plots: dict[str, Path] = {}
    if runs if runs is not None else options.get("runs", False):
        run_plots = _plot_runs(table)
        written.extend(run_plots.values())
    written.append(_write_index(sweep_dir, manifest, table, axes, metrics,
                                [p for p in written if p.parent == plots], run_plots))
    return written


def _plot_options(manifest: dict[str, Any]) -> dict[str, Any]:
    """The sweep's [plots] section, as the manifest keeps it."""
    from fan_sim.sweep.spec import PlotsSection

    options = manifest.get("plots")
    return options if isinstance(options, dict) else PlotsSection().model_dump()


def _numeric(series: Any) -> Any:
    import pandas as pd

    return pd.to_numeric(series, errors="coerce")


def _is_numeric_axis(frame: Any, axis: str) -> bool:
    values = frame[axis].dropna()
    return (len(values) > 0 and values.nunique() >= 2
            and _numeric(values).notna().all() and values.map(type).ne(bool).all())


def _groups(frame: Any, axis: str) -> list[tuple[str, Any]]:
    """One line per controller (all points as one line when the axis is the controller)."""
    if axis == CONTROLLER_AXIS or "controller" not in frame.columns:
        return [("all points", frame)]
    return [(str(k), g) for k, g in frame.groupby("controller", sort=True)]


def _axis_values(frame: Any, axis: str) -> tuple[list[Any], bool]:
    if _is_numeric_axis(frame, axis):
        return sorted(_numeric(frame[axis].dropna()).unique().tolist()), True
    return sorted(frame[axis].dropna().astype(str).unique().tolist()), False


def _metrics_vs_axis(ok: Any, axis: str, metrics: list[str], plots: Path,
                     manifest: dict[str, Any]) -> Path:
    values, numeric = _axis_values(ok, axis)
    cols = min(3, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    fig = new_figure(4.3 * cols, 3.0 * rows + 0.6)
    key = (lambda s: _numeric(s)) if numeric else (lambda s: s.astype(str))
    xs = np.array(values, dtype=float) if numeric else np.arange(len(values))
    for i, metric in enumerate(metrics):
        ax = fig.add_subplot(rows, cols, i + 1)
        groups = _groups(ok, axis)
        for j, (name, group) in enumerate(groups):
            y = _numeric(group[metric])
            stats = y.groupby(key(group[axis])).agg(["mean", "min", "max"])
            stats = stats.reindex(values)
            color = color_for(name, j)
            if numeric:
                ax.margins(x=0.15)
                ax.plot(xs, stats["mean"], marker="o", color=color, label=name, lw=1.6)
                ax.fill_between(xs, stats["min"], stats["max"], color=color, alpha=0.15,
                                lw=0)
            else:  # categories: points with min-max bars, side by side, no joining line
                offset = (j - (len(groups) - 1) / 2) * 0.12
                colors = [color_for(v, k) for k, v in enumerate(values)] \
                    if axis == CONTROLLER_AXIS else [color] * len(values)
                for x, c, (_, st) in zip(xs, colors, stats.iterrows(), strict=True):
                    ax.errorbar(x + offset, st["mean"], yerr=[[st["mean"] - st["min"]],
                                                             [st["max"] - st["mean"]]],
                                fmt="o", color=c, capsize=4, ms=6)
                ax.plot([], [], "o", color=color, label=name)
                ax.set_xlim(-0.6, len(values) - 0.4)
        title = label(metric)
        if metric.startswith("reacquired") and "occlusions_not_reacquired" in ok.columns:
            title += "\n(of the runs that reacquired; text: runs that never did)"
            _mark_never(ax, ok, axis, key, values, xs, groups)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        if not numeric:
            ax.set_xticks(xs, [str(v) for v in values])
        if i >= len(metrics) - cols:
            ax.set_xlabel(axis, fontsize=9)
        if i == 0 and axis != CONTROLLER_AXIS:
            ax.legend(fontsize=8, title="controller", title_fontsize=8)
    how = "line: mean over the other axes and seeds; band: their min-max" if numeric else \
        "dot: mean over the other axes and seeds; bar: their min-max"
    fig.suptitle(f"sweep {manifest.get('name', '')}: metrics against {axis} ({how}; "
                 f"{len(ok)} successful runs)", fontsize=10)
    return save(fig, plots / f"vs_{slug(axis)}.png")


def _mark_never(ax: Any, ok: Any, axis: str, key: Any, values: list[Any], xs: np.ndarray,
                groups: list[tuple[str, Any]]) -> None:
    """Write, at each axis value, how many runs of each line never reacquired the target."""
    from matplotlib.transforms import blended_transform_factory

    where = blended_transform_factory(ax.transData, ax.transAxes)
    for j, (name, group) in enumerate(groups):
        never = (_numeric(group["occlusions_not_reacquired"]) > 0).groupby(
            key(group[axis])).sum().reindex(values)
        for x, n in zip(xs, never, strict=True):
            if n and np.isfinite(n):
                ax.text(x, 0.93 - 0.08 * j, f"{int(n)} never", transform=where,
                        ha="center", va="top", fontsize=7, color=color_for(name, j))


def _heatmap(ok: Any, a: str, b: str, metric: str, plots: Path,
             manifest: dict[str, Any]) -> Path:
    groups = _groups(ok, "")
    xs, _ = _axis_values(ok, a)
    ys, _ = _axis_values(ok, b)
    fig = new_figure(2.4 + (0.9 * len(xs) + 1.2) * len(groups), 1.9 + 0.55 * len(ys))
    cells = [_cells(g, a, b, xs, ys, metric) for _, g in groups]
    finite = np.concatenate([c[0][np.isfinite(c[0])] for c in cells] + [np.zeros(0)])
    vmin, vmax = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    image = None
    for k, ((name, _), (grid, never)) in enumerate(zip(groups, cells, strict=True)):
        ax = fig.add_subplot(1, len(groups), k + 1)
        image = ax.imshow(np.ma.masked_invalid(grid), origin="lower", cmap="viridis",
                          vmin=vmin, vmax=vmax if vmax > vmin else vmin + 1e-9,
                          aspect="auto")
        for (iy, ix), value in np.ndenumerate(grid):
            text = "never" if never[iy, ix] else ("" if not np.isfinite(value)
                                                    else _fmt(float(value)))
            bright = np.isfinite(value) and value > (vmin + vmax) / 2
            ax.text(ix, iy, text, ha="center", va="center", fontsize=8,
                    color="black" if bright else ("tab:red" if never[iy, ix] else "white"))
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        ax.set_xlabel(a, fontsize=9)
        if k == 0:
            ax.set_ylabel(b, fontsize=9)
        ax.set_title(f"controller {name}" if name != "all points" else name, fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=fig.axes, shrink=0.9, label=label(metric))
    fig.suptitle(f"sweep {manifest.get('name', '')}: {label(metric)} (mean per cell)",
                 fontsize=10)
    return save(fig, plots / f"heatmap_{slug(metric)}__{slug(a)}__{slug(b)}.png")


def _cells(group: Any, a: str, b: str, xs: list[Any], ys: list[Any], metric: str
           ) -> tuple[np.ndarray, np.ndarray]:
    grid = np.full((len(ys), len(xs)), np.nan)
    never = np.zeros((len(ys), len(xs)), dtype=bool)
    ga, gb = _numeric(group[a]), _numeric(group[b])
    values = _numeric(group[metric])
    lost = _numeric(group["occlusions_not_reacquired"]) if (
        "occlusions_not_reacquired" in group.columns) else None
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            sel = np.isclose(ga, x) & np.isclose(gb, y)
            v = values[sel].dropna()
            if len(v):
                grid[iy, ix] = float(v.mean())
            # The longest re-acquisition is unbounded if any run never reacquired.
            if metric.startswith("reacquired") and lost is not None and (lost[sel] > 0).any():
                never[iy, ix] = True
                grid[iy, ix] = np.nan
    return grid, never


def _plot_runs(table: Any) -> dict[str, Path]:
    from fan_sim.plot.run import plot_run

    out: dict[str, Path] = {}
    for run_dir, point_id in zip(table["run_dir"], table["point_id"], strict=True):
        path = Path(str(run_dir))
        try:
            out[str(point_id)] = plot_run(path)
        except PlotError:
            continue  # a point that failed before following has nothing to draw
    return out


def _write_index(sweep_dir: Path, manifest: dict[str, Any], table: Any, axes: list[str],
                 metrics: list[str], plots: list[Path], run_plots: dict[str, Path]) -> Path:
    n, failed = len(table), int((table["status"] != "ok").sum())
    total = len(manifest.get("points", [])) or n
    lines = [f"# Sweep `{manifest.get('name', sweep_dir.name)}`", ""]
    if manifest.get("description"):
        lines += [str(manifest["description"]), ""]
    lines += [f"{n} of {total} points run, {n - failed} succeeded, {failed} failed. "
              f"Axes: {', '.join(f'`{a}`' for a in axes) or '(none)'}. "
              f"Full table: [results.csv](results.csv), [results.parquet](results.parquet).",
              "", "## Plots", ""]
    for p in plots:
        lines += [f"![{p.stem}]({p.relative_to(sweep_dir).as_posix()})", ""]
    if not plots:
        lines += ["(no plot: an axis needs two values with successful runs)", ""]
    lines += ["## Results", ""]
    shown = [a for a in axes if a != CONTROLLER_AXIS] + ["controller"]
    columns = ["index", *shown, "status", *metrics[:4], "run"]
    lines.append("| " + " | ".join(columns) + " |")
    lines.append("|" + "---|" * len(columns))
    for _, row in table.head(MAX_INDEX_ROWS).iterrows():
        run = _run_link(sweep_dir, row, run_plots)
        status = row["status"] if row["status"] == "ok" else \
            f"{row['status']}: {str(row['error'])[:120]}".replace("|", "/")
        cells = [str(row["index"]), *(_fmt(row.get(a)) for a in shown), status,
                 *(_fmt(row.get(m)) for m in metrics[:4]), run]
        lines.append("| " + " | ".join(cells) + " |")
    if n > MAX_INDEX_ROWS:
        lines += ["", f"({n - MAX_INDEX_ROWS} more rows in results.csv)"]
    path = sweep_dir / INDEX
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _run_link(sweep_dir: Path, row: Any, run_plots: dict[str, Path]) -> str:
    run_dir = Path(str(row["run_dir"]))
    try:
        rel = run_dir.resolve().relative_to(sweep_dir.resolve()).as_posix()
    except ValueError:
        rel = str(run_dir)
    plot = run_plots.get(str(row["point_id"]))
    return f"[{row['point_id']}]({rel})" + (f" ([plot]({rel}/{plot.name}))" if plot else "")


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "—"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)
