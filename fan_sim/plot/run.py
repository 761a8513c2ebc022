"""The plot of one run: where the target and the follower went, and how the loop did."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fan_sim.plot.common import PlotError, new_figure, save
from fan_sim.trace import TRACE_FILE, read_trace

RUN_PLOT = "run.png"
OCCLUDED_COLOR = "0.55"
LOST_COLOR = "tab:red"


def plot_run(run_dir: Path, out: Path | None = None) -> Path:
    """Write `run.png` (or `out`) from the run's trace.parquet and summary.json."""
    trace_path = run_dir / TRACE_FILE
    if not trace_path.is_file():
        raise PlotError(f"{run_dir}: no {TRACE_FILE} to plot (the run wrote none)")
    cols, meta = read_trace(trace_path)
    if len(cols["t"]) == 0:
        raise PlotError(f"{trace_path}: no frames were traced (the run ended before following)")
    summary = _read_summary(run_dir)
    xs, ys = _extent(cols, meta)
    aspect = np.ptp(ys) / max(np.ptp(xs), 1e-6)
    if aspect < 0.8:  # a wide course: the top view above the time series, full width
        view_h = float(np.clip(11.0 * aspect, 2.5, 6.0))
        fig = new_figure(11.0, view_h + 6.0)
        grid = fig.add_gridspec(4, 1, height_ratios=(view_h, 2.0, 2.0, 2.0))
        top, series = grid[0, 0], (grid[1, 0], grid[2, 0], grid[3, 0])
    else:  # a tall or square one: beside them
        fig = new_figure(13.0, 6.5)
        grid = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.25))
        top, series = grid[:, 0], (grid[0, 1], grid[1, 1], grid[2, 1])
    _top_view(fig.add_subplot(top), cols, meta, xs, ys, legend_outside=aspect < 0.8)
    ax_err = fig.add_subplot(series[0])
    ax_conf = fig.add_subplot(series[1], sharex=ax_err)
    ax_cmd = fig.add_subplot(series[2], sharex=ax_err)
    _time_series(ax_err, ax_conf, ax_cmd, cols)
    fig.suptitle(_title(summary, meta), fontsize=11)
    return save(fig, out or run_dir / RUN_PLOT)


def _read_summary(run_dir: Path) -> dict[str, Any]:
    try:
        data = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _title(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    name = summary.get("scenario", meta.get("scenario", "run"))
    parts = [f"{name}", f"controller {summary.get('controller', meta.get('controller', '?'))}"]
    for key, fmt in (("tracking_error_mean_m", "tracking error {:.2f} m"),
                     ("following_error_mean_m", "following error {:.2f} m"),
                     ("lost_time_s", "lost {:.1f} s")):
        if isinstance(summary.get(key), (int, float)):
            parts.append(fmt.format(summary[key]))
    if summary.get("completed") is False:
        parts.append("DID NOT COMPLETE")
    return " | ".join(parts)


def _spans(mask: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """[start, end) times of the runs of True in `mask`."""
    spans = []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        spans.append((float(t[a]), float(t[b - 1]) + dt))
    return spans


def _extent(cols: dict[str, np.ndarray], meta: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """x and y of everything the top view shows."""
    tunnels = [_rectangle(t) for t in meta.get("tunnels", [])]
    xs = np.concatenate([cols["target_x"], cols["vehicle_x"]] + [r[:, 0] for r in tunnels])
    ys = np.concatenate([cols["target_y"], cols["vehicle_y"]] + [r[:, 1] for r in tunnels])
    return xs[np.isfinite(xs)], ys[np.isfinite(ys)]


def _top_view(ax: Any, cols: dict[str, np.ndarray], meta: dict[str, Any], xs: np.ndarray,
              ys: np.ndarray, legend_outside: bool) -> None:
    from matplotlib.patches import Polygon

    for tunnel in meta.get("tunnels", []):
        ax.add_patch(Polygon(_rectangle(tunnel), closed=True, facecolor="0.85",
                             edgecolor="0.4", lw=1, zorder=1,
                             label="tunnel" if tunnel is meta["tunnels"][0] else None))
        ax.annotate(tunnel["name"], (tunnel["x"], tunnel["y"]), ha="center", va="center",
                    fontsize=8, color="0.3", zorder=2)
    for d in meta.get("distractors", []):
        ax.plot(d["x"], d["y"], marker="D", color="tab:purple", ms=6, ls="none", zorder=2,
                label="distractor" if d is meta["distractors"][0] else None)
    tx, ty, vx, vy = cols["target_x"], cols["target_y"], cols["vehicle_x"], cols["vehicle_y"]
    occluded = cols["target_occluded"] > 0.5
    ax.plot(tx, ty, color="tab:green", lw=2.2, label=f"target ({meta.get('target', '?')})",
            zorder=3)
    if occluded.any():
        hidden = np.where(occluded, ty, np.nan)
        ax.plot(tx, hidden, color="k", lw=3.5, alpha=0.7, solid_capstyle="butt", zorder=6,
                label="target occluded")
    ax.plot(vx, vy, color="tab:blue", lw=1.4, label="follower", zorder=5)
    lost = cols["state"] == "lost"
    if lost.any():
        ax.plot(vx[lost], vy[lost], ls="none", marker="x", ms=5, color=LOST_COLOR, zorder=7,
                label="follower lost the target")
    ax.plot(tx[0], ty[0], "o", color="tab:green", ms=7, zorder=7)
    ax.plot(vx[0], vy[0], "o", color="tab:blue", ms=7, zorder=7, label="start (o)")
    span = max(np.ptp(xs), np.ptp(ys), 1.0)
    pad = 0.1 * span
    if legend_outside:  # wide: fit the course
        ax.set_xlim(xs.min() - pad, xs.max() + pad)
        ax.set_ylim(ys.min() - pad, ys.max() + pad)
    else:  # square, so that a short track is not squeezed into a sliver
        cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
        ax.set_xlim(cx - span / 2 - pad, cx + span / 2 + pad)
        ax.set_ylim(cy - span / 2 - pad, cy + span / 2 + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x, east (m)")
    ax.set_ylabel("y, north (m)")
    ax.set_title("top view", fontsize=10)
    ax.grid(alpha=0.3)
    if legend_outside:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    else:
        ax.legend(loc="best", fontsize=8, framealpha=0.85)


def _rectangle(tunnel: dict[str, Any]) -> np.ndarray:
    yaw = math.radians(tunnel["yaw_deg"])
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = tunnel["length_m"] / 2, tunnel["width_m"] / 2
    corners = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    return corners @ np.array([[c, s], [-s, c]]) + np.array([tunnel["x"], tunnel["y"]])


def _time_series(ax_err: Any, ax_conf: Any, ax_cmd: Any, cols: dict[str, np.ndarray]) -> None:
    t = cols["t"]
    occluded = _spans(cols["target_occluded"] > 0.5, t)
    lost = _spans(cols["state"] == "lost", t)
    for i, ax in enumerate((ax_err, ax_conf, ax_cmd)):
        for a, b in occluded:
            ax.axvspan(a, b, color=OCCLUDED_COLOR, alpha=0.35, lw=0,
                       label="target occluded" if i == 0 and (a, b) == occluded[0] else None)
        for a, b in lost:
            ax.axvspan(a, b, color=LOST_COLOR, alpha=0.15, lw=0,
                       label="follower lost" if i == 0 and (a, b) == lost[0] else None)
        ax.grid(alpha=0.3)
    servo = np.hypot(cols["servo_error_x"], cols["servo_error_y"])
    ax_err.plot(t, cols["tracking_error_m"], color="tab:blue", lw=1.3,
                label="tracking error (true, xy)")
    ax_err.plot(t, servo, color="tab:orange", lw=1.0, label="servo error (perceived)")
    ax_err.set_ylabel("error (m)")
    ax_err.legend(loc="upper left", fontsize=8, ncols=2)
    ax_conf.plot(t, cols["confidence"], color="tab:green", lw=1.2, label="tracker confidence")
    ax_conf.plot(t, cols["target_in_view"], color="0.45", lw=0.8, ls=":",
                 label="target centre in the image (1) or not (0)")
    ax_conf.set_ylim(-0.05, 1.1)
    ax_conf.set_ylabel("confidence")
    ax_conf.legend(loc="lower left", fontsize=8, ncols=2)
    ax_cmd.plot(t, cols["command_vx"], color="tab:red", lw=1.1, label="vx (east)")
    ax_cmd.plot(t, cols["command_vy"], color="tab:purple", lw=1.1, label="vy (north)")
    ax_cmd.set_ylabel("command (m/s)")
    ax_cmd.set_xlabel("simulated time (s)")
    ax_cmd.legend(loc="upper left", fontsize=8, ncols=2)
    for ax in (ax_err, ax_conf):
        ax.tick_params(labelbottom=False)
