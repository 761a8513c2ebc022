"""A sweep through Ray: a local Ray with 2 CPUs runs two points of the tiny sweep, with
the same results as the local process pool."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from fan_sim.sweep.engine import SweepOutcome, run_sweep
from fan_sim.sweep.spec import SweepSpec, load_sweep
from fan_sim.sweep.table import NONDETERMINISTIC

ray = pytest.importorskip("ray")


def test_ray_runs_the_sweep_like_the_local_pool(tiny_spec: SweepSpec,
                                                tiny_sweep: SweepOutcome,
                                                tmp_path: Path) -> None:
    from fan_sim.sweep.executor import RayExecutor

    assert tiny_spec.source is not None
    text = tiny_spec.source.read_text().replace(", [30.0, 30.0]", "")
    (tmp_path / "two.toml").write_text(text)
    spec = load_sweep(tmp_path / "two.toml")  # the tiny sweep's two points that succeed

    ray.init(address="local", num_cpus=2, include_dashboard=False, configure_logging=False,
             log_to_driver=False)
    try:
        executor = RayExecutor(workers=None, timeout_s=120.0)
        assert executor.workers == 2
        outcome = run_sweep(spec, tmp_path / "ray", executor, progress=False)
        executor.close()  # it joined a Ray it did not start: leaves it running
        assert ray.is_initialized()
    finally:
        ray.shutdown()
    assert (outcome.ran, outcome.failed) == (2, 0)
    local = pd.read_parquet(tiny_sweep.table).set_index("point_id")
    remote = pd.read_parquet(outcome.table).set_index("point_id")
    assert set(remote.index) < set(local.index)  # the same points: the same ids
    keep = [c for c in remote.columns if c not in (*NONDETERMINISTIC, "index", "error")]
    pd.testing.assert_frame_equal(local.loc[remote.index, keep], remote[keep],
                                  check_dtype=False)
    assert (remote["tracking_error_mean_m"] > 0).all()
