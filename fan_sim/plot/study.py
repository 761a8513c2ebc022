"""The plots of a tuning study: the search, and the tuned variants on held-out seeds.

- `study.png`: per variant, each trial's objective and the best so far; below, the
  objective against each tuned gain (one colour per variant).
- `heldout.png`: per metric of the objective and the objective itself, one bar per
  variant (and the scenarios' own, untuned servo), on the held-out seeds.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fan_sim.plot.common import PlotError, color_for, label, new_figure, save

STUDY_PLOT = "study.png"
HELDOUT_PLOT = "heldout.png"


def plot_study(tune_dir: Path, studies: dict[str, Any] | None = None) -> list[Path]:
    """Write study.png (and heldout.png when heldout.csv exists) for a tune folder."""
    if studies is None:
        studies = _load_studies(tune_dir)
    written = [_study(tune_dir, studies)]
    heldout = tune_dir / "heldout.csv"
    if heldout.is_file():
        import pandas as pd

        weights = json.loads((tune_dir / "tune.json").read_text()).get("objective", {})
        written.append(plot_heldout(tune_dir, pd.read_csv(heldout), weights))
    return written


def _load_studies(tune_dir: Path) -> dict[str, Any]:
    import optuna

    from fan_sim.tune import MANIFEST, STUDY_DB

    try:
        manifest = json.loads((tune_dir / MANIFEST).read_text())
    except (OSError, ValueError) as exc:
        raise PlotError(f"{tune_dir}: no readable {MANIFEST} ({exc})") from None
    storage = f"sqlite:///{(tune_dir / STUDY_DB).resolve()}"
    return {v: optuna.load_study(study_name=f"{manifest['name']}:{v}", storage=storage)
            for v in manifest.get("variants", [])}


def _study(tune_dir: Path, studies: dict[str, Any]) -> Path:
    from matplotlib.ticker import MaxNLocator

    # The gains most variants share first (kp), then the others.
    uses: dict[str, int] = {}
    for study in studies.values():
        for p in {p for t in study.trials for p in t.params}:
            uses[p] = uses.get(p, 0) + 1
    params = sorted(uses, key=lambda p: (-uses[p], p))
    cols = max(len(studies), len(params), 1)
    fig = new_figure(3.6 * cols, 6.4)
    grid = fig.add_gridspec(2, cols)
    for k, (name, study) in enumerate(studies.items()):
        ax = fig.add_subplot(grid[0, k])
        done = [t for t in study.trials if t.value is not None]
        failed = [t.number for t in study.trials if t.value is None]
        if done:
            xs = [t.number for t in done]
            ys = [t.value for t in done]
            ax.plot(xs, ys, "o", color=color_for(name, k), ms=4, label="trial")
            ax.plot(xs, np.minimum.accumulate(ys), "-", color="k", lw=1.2, label="best so far")
        if failed:
            ax.plot(failed, [ax.get_ylim()[1] if done else 0.0] * len(failed), "x",
                    color="tab:red", label="failed")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(f"{name}: objective per trial", fontsize=9)
        ax.set_xlabel("trial", fontsize=8)
        ax.grid(alpha=0.3)
        if k == 0:
            ax.set_ylabel("objective (lower is better)", fontsize=8)
            ax.legend(fontsize=7)
    for j, param in enumerate(params):
        ax = fig.add_subplot(grid[1, j])
        for k, (name, study) in enumerate(studies.items()):
            pts = [(t.params[param], t.value) for t in study.trials
                   if param in t.params and t.value is not None]
            if pts:
                x, y = zip(*pts, strict=True)
                ax.plot(x, y, "o", ms=4, alpha=0.75, color=color_for(name, k))
        ax.set_xlabel(param, fontsize=8)
        ax.grid(alpha=0.3)
        if j == 0:
            ax.set_ylabel("objective", fontsize=8)
    if params:
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], ls="none", marker="o", color=color_for(name, k), label=name)
                   for k, name in enumerate(studies)]
        fig.legend(handles=handles, loc="outside lower center", ncols=len(studies),
                   fontsize=8, title="variant (bottom row)", title_fontsize=8)
    name = next(iter(studies.values())).study_name.split(":")[0] if studies else tune_dir.name
    fig.suptitle(f"tuning study {name}: the search (top) and the objective against "
                 f"each gain (bottom)", fontsize=10)
    return save(fig, tune_dir / STUDY_PLOT)


def plot_heldout(tune_dir: Path, table: Any, weights: dict[str, float]) -> Path:
    if table is None or len(table) == 0:
        raise PlotError(f"{tune_dir}: no held-out results to plot")
    wanted = ["heldout_objective", *weights, "following_error_mean_m", "tracking_error_p95_m"]
    metrics = [m for m in dict.fromkeys(wanted) if m in table.columns]
    fig = new_figure(max(3.0 * len(metrics), 6.0), 3.6)
    variants = [str(v) for v in table["variant"]]
    for i, metric in enumerate(metrics):
        ax = fig.add_subplot(1, len(metrics), i + 1)
        values = [float(v) if v is not None else math.nan for v in table[metric]]
        colors = ["0.6" if v == "untuned" else color_for(v, k) for k, v in enumerate(variants)]
        bars = ax.bar(range(len(variants)), values, color=colors)
        for bar, v in zip(bars, values, strict=True):
            if math.isfinite(v):
                ax.annotate(f"{v:.3g}", (bar.get_x() + bar.get_width() / 2, v),
                            ha="center", va="bottom", fontsize=7)
        ax.set_xticks(range(len(variants)), variants, fontsize=8)
        ax.set_title("objective" if metric == "heldout_objective" else label(metric),
                     fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("tuned variants on the held-out seeds (mean over the points; lower is "
                 "better; objective = the weighted sum tuned for)", fontsize=10)
    return save(fig, tune_dir / HELDOUT_PLOT)
