"""Plots: a run's, a sweep's (metric against each axis, heatmaps) and the index page."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fan_sim.sweep.engine import MANIFEST, SweepOutcome
from fan_sim.sweep.table import JOURNAL

pytest.importorskip("matplotlib")

from fan_sim.plot import PlotError, plot_path  # noqa: E402
from fan_sim.plot.sweep import plot_sweep  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's header; asserts it is one and holds a real picture."""
    data = path.read_bytes()
    assert data[:8] == PNG, path
    assert len(data) > 15_000, f"{path} is {len(data)} bytes: nearly empty"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_sweep_plots_and_index(tiny_sweep: SweepOutcome) -> None:
    written = plot_path(tiny_sweep.out_dir)
    names = {p.name for p in written}
    # vehicle.start has one value among the successful points: no plot against it
    assert {"vs_servo_kp.png", "index.md"} == names
    for p in written:
        if p.suffix == ".png":
            w, h = _png_size(p)
            assert w >= 500 and h >= 300
    index = (tiny_sweep.out_dir / "index.md").read_text()
    assert "![vs_servo_kp](plots/vs_servo_kp.png)" in index
    rows = [line for line in index.splitlines() if line.startswith("| ")
            and line[2:3].isdigit()]
    assert len(rows) == 4
    assert sum("failed: " in r and "not in the camera" in r for r in rows) == 2
    assert "4 of 4 points run, 2 succeeded, 2 failed" in index


def test_run_plot(tiny_sweep: SweepOutcome) -> None:
    table = pd.read_parquet(tiny_sweep.out_dir / "results.parquet")
    ok = Path(table[table["status"] == "ok"]["run_dir"].iloc[0])
    (path,) = plot_path(ok)
    assert path == ok / "run.png"
    w, h = _png_size(path)
    assert w >= 900 and h >= 500
    failed = Path(table[table["status"] == "failed"]["run_dir"].iloc[0])
    with pytest.raises(PlotError, match="no frames were traced"):
        plot_path(failed)  # it failed before following: nothing to draw


def _fake_sweep(folder: Path) -> Path:
    """A sweep folder with a synthetic journal over two numeric axes (no runs needed)."""
    points, lines = [], []
    for i, (length, speed, kind) in enumerate(
            (a, b, c) for a in (1.0, 2.0, 3.0) for b in (0.5, 1.0) for c in ("p", "pid")):
        params = {"tunnels.tunnel.length_m": length, "targets.car.motion.speed_mps": speed,
                  "servo.kind": kind}
        points.append({"index": i, "point_id": f"id{i}", "base": "rc_car", "params": params})
        reacquired = None if length == 3.0 else 0.1 * length
        summary = {"tracking_error_mean_m": 0.2 * length + speed + (kind == "p"),
                   "occlusions": [{"start_s": 1.0, "end_s": 2.0,
                                   "reacquired_after_s": reacquired}]}
        lines.append(json.dumps({"point_id": f"id{i}", "status": "ok", "seed": 0,
                                 "controller": kind, "error": None, "elapsed_s": 1.0,
                                 "node": "here", "run_dir": str(folder / "points" / f"id{i}"),
                                 "summary": summary}))
    folder.mkdir(parents=True)
    (folder / JOURNAL).write_text("\n".join(lines) + "\n")
    (folder / MANIFEST).write_text(json.dumps({
        "name": "fake", "axes": list(points[0]["params"]), "points": points}))
    return folder


def test_heatmap_over_two_numeric_axes(tmp_path: Path) -> None:
    folder = _fake_sweep(tmp_path / "fake")
    written = {p.name: p for p in plot_sweep(folder)}
    heat = ("heatmap_reacquired_after_max_s__tunnels_tunnel_length_m__"
            "targets_car_motion_speed_mps.png")
    assert heat in written
    assert {"vs_tunnels_tunnel_length_m.png", "vs_targets_car_motion_speed_mps.png",
            "vs_servo_kind.png"} <= set(written)
    w, h = _png_size(written[heat])
    assert w > h  # one panel per controller, side by side


def test_heatmap_cells(tmp_path: Path) -> None:
    from fan_sim.plot.sweep import _cells
    from fan_sim.sweep.engine import load_manifest
    from fan_sim.sweep.table import ResultsTable, to_frame

    folder = _fake_sweep(tmp_path / "fake")
    table = to_frame(ResultsTable.from_manifest(folder, load_manifest(folder)).rows())
    grid, never = _cells(table[table["controller"] == "p"], "tunnels.tunnel.length_m",
                         "targets.car.motion.speed_mps", [1.0, 2.0, 3.0], [0.5, 1.0],
                         "reacquired_after_max_s")
    assert grid.shape == (2, 3)
    np.testing.assert_allclose(grid[:, :2], [[0.1, 0.2], [0.1, 0.2]])
    assert np.isnan(grid[:, 2]).all() and never[:, 2].all() and not never[:, :2].any()


def test_plot_refuses_what_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(PlotError, match="not a folder"):
        plot_path(tmp_path / "missing")
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(PlotError, match="without trace.parquet"):
        plot_path(tmp_path)
