"""The per-frame trace a run writes (trace.parquet): one row per frame of the summary,
agreeing with the summary's metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fan_sim.runner import RunOptions, run_scenario
from fan_sim.scenario import load_scenario
from fan_sim.trace import FLOAT_COLUMNS, TRACE_FILE, read_trace


@pytest.fixture(scope="module")
def car_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("trace")
    run_scenario(load_scenario("rc_car"), out,
                 RunOptions(duration_s=1.5, record=False, progress=False, land=False))
    return out


def test_trace_rows_match_the_summary(car_run: Path) -> None:
    import json

    summary = json.loads((car_run / "summary.json").read_text())
    cols, meta = read_trace(car_run / TRACE_FILE)
    assert set(FLOAT_COLUMNS) | {"state"} == set(cols)
    assert len(cols["t"]) == summary["frames"] == 45  # 1.5 s at 30 Hz
    # Frames come at 30 Hz on the 4 ms physics grid.
    assert np.all(np.abs(np.diff(cols["t"]) - 1 / 30) <= 0.004 + 1e-9)
    assert cols["tracking_error_m"].mean() == pytest.approx(summary["tracking_error_mean_m"],
                                                            abs=1e-9)
    states, counts = np.unique(cols["state"], return_counts=True)
    assert dict(zip(states, counts.tolist(), strict=True)) == summary["follower_states"]
    # The car waits at its start (1.5, 1.8) until 8 s; the drone flies at 4 m, the
    # altitude band climbing at 0.5 m/s while the car is off the image's centre.
    np.testing.assert_allclose(cols["target_x"], 1.5, atol=1e-6)
    assert np.all(cols["vehicle_z"] > 3.7)
    assert np.all(cols["vehicle_z"] - 4.0 < 0.3 + 0.5 * (cols["t"] - cols["t"][0]))
    follow = cols["state"] == "follow"
    assert np.isfinite(cols["command_vx"][follow]).all()
    confidence = cols["confidence"][follow]  # NaN: a frame the tracker missed
    assert np.isfinite(confidence).mean() > 0.9 and np.nanmin(confidence) > 0.3
    assert meta["target"] == "car" and meta["controller"] == "p"
    assert meta["tunnels"] == [{"name": "tunnel", "x": 1.5, "y": -1.8, "yaw_deg": 0.0,
                                "length_m": 1.5, "width_m": pytest.approx(0.72)}]


def _pose(x: float, y: float, z: float) -> object:
    from fan_core.types import Pose

    return Pose(np.array([x, y, z]), np.array([1.0, 0.0, 0.0, 0.0]))


def _fake_frame(t: float) -> tuple[object, object]:
    """The parts of a SimFrame and a FollowerStep that the trace reads."""
    from types import SimpleNamespace

    from fan_core.follower import FollowerState

    truth = SimpleNamespace(pose=_pose(t, 0.0, 0.0), occluded=False,
                            in_view=True, pixel_count=100)
    sim = SimpleNamespace(frame=SimpleNamespace(timestamp=t), truth_of=lambda _n: truth)
    step = SimpleNamespace(error=None, command=None, perception=None, target_pixel=None,
                           state=FollowerState.FOLLOW)
    return sim, step


def test_a_long_trace_streams_in_row_groups_and_reads_back_whole(tmp_path: Path) -> None:
    from fan_sim.trace import TraceRecorder

    path = tmp_path / TRACE_FILE
    trace = TraceRecorder("car", {"scenario": "s"}, path=path, row_group_rows=100)
    vehicle = _pose(0.0, 0.0, 4.0)
    for k in range(1050):
        trace.on_frame(*_fake_frame(k / 30), vehicle)  # type: ignore[arg-type]
        assert len(trace.columns()["t"]) <= 100  # memory holds one row group at most
    assert len(trace) == 1050
    assert not path.exists()  # still streaming to the .tmp until written
    assert trace.write() == path
    import pyarrow.parquet as pq

    assert pq.ParquetFile(path).num_row_groups == 11
    cols, meta = read_trace(path)
    np.testing.assert_allclose(cols["t"], np.arange(1050) / 30)
    np.testing.assert_allclose(cols["tracking_error_m"], np.arange(1050) / 30)
    assert meta == {"target": "car", "scenario": "s"}
    assert trace.write(path) == path and len(read_trace(path)[0]["t"]) == 1050  # idempotent
