"""Plots of runs, sweeps and tuning studies (matplotlib, PNG): what `fan plot` writes.

- `plot_run(run_dir)`: `run.png`, a top view of the target's and the follower's paths
  with occlusions and losses marked, beside errors, confidence and commands over time
  (from the run's trace.parquet and summary.json).
- `plot_sweep(sweep_dir)`: under plots/, each metric against each axis with one line per
  controller, heatmaps over pairs of numeric axes, and index.md listing them with the
  table.
- `plot_study(tune_dir)` (fan_sim.plot.study): the tuning study.

Figures are drawn with matplotlib's object-oriented API on the Agg canvas: no pyplot,
no display, no global state.
"""

from __future__ import annotations

from pathlib import Path

from fan_sim.plot.common import PlotError, require_plotting

__all__ = ["PlotError", "plot_path", "require_plotting"]


def plot_path(path: Path, runs: bool = False) -> list[Path]:
    """Plot a run folder, a sweep folder or a tune folder, whichever `path` is."""
    from fan_sim.sweep.engine import MANIFEST
    from fan_sim.trace import TRACE_FILE

    require_plotting()
    if not path.is_dir():
        raise PlotError(f"{path} is not a folder; give a run, sweep or tune folder")
    if (path / MANIFEST).is_file():
        from fan_sim.plot.sweep import plot_sweep

        return plot_sweep(path, runs=runs)
    if (path / "tune.json").is_file():
        from fan_sim.plot.study import plot_study

        return plot_study(path)
    if (path / TRACE_FILE).is_file():
        from fan_sim.plot.run import plot_run

        return [plot_run(path)]
    if (path / "summary.json").is_file():
        raise PlotError(f"{path} holds a run without {TRACE_FILE} (written by fan runs "
                        f"since sweeps were added); run it again to plot it")
    raise PlotError(f"{path} holds no run (summary.json + {TRACE_FILE}), sweep (sweep.json) "
                    f"or tuning study (tune.json)")
