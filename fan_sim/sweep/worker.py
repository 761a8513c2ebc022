"""One point of a sweep, run where an executor puts it (a local child process, a Ray task).

`run_point(task)` never raises: a run that fails, or code that crashes, comes back as a
`PointResult` with status "failed", the error, and whatever summary the run wrote. Its
output (progress, warnings, a traceback) goes to `log.txt` in the point's run folder, so
that the sweep's own progress bar stays readable.
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import fan_sim  # noqa: F401 - sets MUJOCO_GL before mujoco is imported
from fan_sim.runner import RunOptions, run_scenario
from fan_sim.scenario import Scenario

Status = Literal["ok", "failed"]
LOG_FILE = "log.txt"
POINT_FILE = "point.json"


@dataclass(frozen=True)
class PointTask:
    """What a worker needs to run one point; plain data, so it pickles to any process."""

    point_id: str
    scenario: dict[str, Any]  # Scenario.model_dump()
    source: str | None  # the scenario file (queries' image paths are relative to it)
    run_dir: str
    params: dict[str, Any] = field(default_factory=dict)
    record: bool = False
    image_every: int = 3
    land: bool = True
    threads: int = 1

    @classmethod
    def for_scenario(cls, point_id: str, scenario: Scenario, run_dir: Path,
                     params: dict[str, Any] | None = None, **options: Any) -> PointTask:
        return cls(point_id, scenario.model_dump(),
                   str(scenario.source) if scenario.source else None, str(run_dir),
                   dict(params or {}), **options)


@dataclass(frozen=True)
class PointResult:
    point_id: str
    status: Status
    error: str | None
    summary: dict[str, Any] | None
    run_dir: str
    elapsed_s: float
    node: str

    @classmethod
    def failed(cls, task: PointTask, error: str, elapsed_s: float,
               summary: dict[str, Any] | None = None) -> PointResult:
        return cls(task.point_id, "failed", error, summary, task.run_dir, round(elapsed_s, 3),
                   socket.gethostname())


def run_point(task: PointTask) -> PointResult:
    """Run one point in this process (see module doc)."""
    started = time.perf_counter()
    out = Path(task.run_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / POINT_FILE).write_text(json.dumps(
            {"point_id": task.point_id, "params": task.params, "source": task.source},
            indent=2, default=str) + "\n")
    except OSError as exc:
        return PointResult.failed(task, f"cannot write the run folder {out}: {exc}",
                                  time.perf_counter() - started)
    with _output_to(out / LOG_FILE):
        _limit_threads(task.threads)
        try:
            scenario = Scenario.model_validate(task.scenario)
            scenario = scenario.model_copy(
                update={"source": Path(task.source) if task.source else None})
            options = RunOptions(record=task.record, image_every=task.image_every,
                                 progress=False, land=task.land)
            result = run_scenario(scenario, out, options)
        except Exception as exc:  # noqa: BLE001 - a failed point is a result, not a crash
            traceback.print_exc()
            return PointResult.failed(task, f"{type(exc).__name__}: {exc}",
                                      time.perf_counter() - started, _summary_if_any(out))
    elapsed = round(time.perf_counter() - started, 3)
    status: Status = "ok" if result.completed else "failed"
    error = None if result.completed else "the run did not complete"
    return PointResult(task.point_id, status, error, result.summary, task.run_dir, elapsed,
                       socket.gethostname())


def _summary_if_any(out: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _limit_threads(n: int) -> None:
    """Points run side by side: each keeps to its share of the cores."""
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(max(1, n))
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(max(1, n))


@contextmanager
def _output_to(path: Path) -> Iterator[None]:
    """Send this process's stdout and stderr (C code's too) to `path`, then restore them."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(path, "ab") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
