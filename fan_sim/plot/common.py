"""What the plots share: the optional dependencies, the canvas, names and labels."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.figure import Figure

SWEEP_EXTRA = 'pip install -e ".[sweep]"'
DPI = 90

# Metrics and how a reader should read them; the others get their key as label.
LABELS = {
    "following_error_mean_m": "following error, mean (m)",
    "tracking_error_mean_m": "tracking error, mean (m)",
    "tracking_error_p95_m": "tracking error, p95 (m)",
    "target_in_view_fraction": "target in view (fraction)",
    "detection_fp": "false-positive frames",
    "detection_tp": "true-positive frames",
    "mask_iou_mean": "mask IoU, mean",
    "reacquired_after_max_s": "re-acquisition after occlusion, max (s)",
    "reacquired_after_mean_s": "re-acquisition after occlusion, mean (s)",
    "lost_time_s": "time lost (s)",
    "false_lock_frames": "false-lock frames",
    "real_time_factor": "real-time factor",
    "follower_states.lost": "frames with the target lost",
}
DEFAULT_METRICS = (
    "tracking_error_mean_m", "following_error_mean_m", "tracking_error_p95_m",
    "reacquired_after_max_s", "follower_states.lost", "target_in_view_fraction",
    "mask_iou_mean", "detection_fp", "lost_time_s", "false_lock_frames",
)
CONTROLLER_COLORS = {"p": "tab:blue", "pid": "tab:orange"}


class PlotError(ValueError):
    """Nothing to plot, or plotting is not installed; str() says what to do."""


def require_plotting() -> None:
    missing = []
    for module in ("matplotlib", "pandas", "pyarrow"):
        try:
            __import__(module)
        except ImportError:
            missing.append(module)
    if missing:
        raise PlotError(f"plots need {', '.join(missing)}: {SWEEP_EXTRA}")


def new_figure(width_in: float, height_in: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=DPI, pil_kwargs={"optimize": True})
    tmp.replace(path)
    return path


def label(metric: str) -> str:
    return LABELS.get(metric, metric)


def slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")


def color_for(controller: Any, i: int) -> str:
    return CONTROLLER_COLORS.get(str(controller), f"C{i + 2}")
