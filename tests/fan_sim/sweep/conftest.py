"""A tiny sweep shared by the sweep tests: 4 points of 1 s on the brick scenario, two of
which fail (the vehicle starts where the brick is out of view, so the simulated user
cannot click on it)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from fan_sim.sweep.engine import SweepOutcome, run_sweep
from fan_sim.sweep.executor import LocalExecutor
from fan_sim.sweep.spec import SweepSpec, load_sweep

pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

TINY = """
[sweep]
name = "tiny"
scenarios = ["brick"]
duration_s = 1.0
land = false
timeout_s = 120.0

[axes]
servo.kp = [1.0, 2.5]
"vehicle.start" = [[0.0, -0.5], [30.0, 30.0]]

[plots]
metrics = ["tracking_error_mean_m", "detection_tp", "reacquired_after_max_s"]
"""
OUT_OF_VIEW = "[30.0, 30.0]"


def write_spec(folder: Path, text: str = TINY, name: str = "tiny.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(text)
    return path


@pytest.fixture
def spec_file(tmp_path: Path) -> Callable[..., Path]:
    """spec_file(text=TINY, name=...) writes a sweep file into the test's folder."""
    def make(text: str = TINY, name: str = "spec.toml") -> Path:
        return write_spec(tmp_path, text, name)
    return make


@pytest.fixture(scope="session")
def tiny_spec(tmp_path_factory: pytest.TempPathFactory) -> SweepSpec:
    return load_sweep(write_spec(tmp_path_factory.mktemp("spec")))


@pytest.fixture(scope="session")
def tiny_sweep(tiny_spec: SweepSpec, tmp_path_factory: pytest.TempPathFactory
               ) -> SweepOutcome:
    out = tmp_path_factory.mktemp("tiny") / "sweep"
    return run_sweep(tiny_spec, out, LocalExecutor(workers=2, timeout_s=120.0),
                     progress=False)
