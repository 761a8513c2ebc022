"""Where the points of a sweep (and the trials of a tune) run.

Both executors take `PointTask`s and yield `PointResult`s as points finish, at most
`workers` at once, each point in a process of its own; a point that runs past its
timeout is killed and comes back failed ("timed out after N s"), a process that dies
comes back failed with its exit code, and the other points go on.

- `LocalExecutor`: one child process per point, from a forkserver that has imported fan
  once (so a child starts in milliseconds, not the seconds that importing torch and
  MuJoCo takes, and never inherits an OpenGL context: MuJoCo's EGL context does not
  survive fork). A process per point rather than a `ProcessPoolExecutor` worker per
  core: killing a timed-out point's worker breaks a whole `ProcessPoolExecutor` and
  fails every point running beside it.
- `RayExecutor`: one Ray task (num_cpus=1) per point on a local Ray or a cluster
  (`ray start --head`, `ray start --address`); a timed-out task is cancelled with force,
  which kills its worker process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any, Protocol

from fan_sim.sweep.worker import PointResult, PointTask, run_point

RAY_EXTRA = 'pip install -e ".[ray]"'


class ExecutorError(RuntimeError):
    """The executor could not start (e.g. no Ray, or no cluster at the address)."""


class Executor(Protocol):
    workers: int

    def threads_per_point(self) -> int:
        """torch / OpenCV threads a point may use beside the others."""
        ...

    def run(self, tasks: Iterable[PointTask]) -> Iterator[PointResult]:
        """Run the tasks, at most `workers` at once; yield each result as it finishes."""
        ...

    def close(self) -> None: ...


def timed_out(task: PointTask, timeout_s: float, elapsed_s: float) -> PointResult:
    return PointResult.failed(task, f"timed out after {timeout_s:g} s", elapsed_s)


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
        os.cpu_count() or 1)


def _child_main(task: PointTask, conn: Connection) -> None:
    # Ctrl-C reaches the whole process group: the parent decides what happens to the
    # points (it kills them), so a child must not record an interrupted run as failed.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn.send(run_point(task))
    conn.close()


@dataclass
class _Running:
    task: PointTask
    process: BaseProcess
    conn: Connection
    started: float


class LocalExecutor:
    """Points in child processes on this machine (see module doc)."""

    def __init__(self, workers: int | None = None, timeout_s: float = 900.0) -> None:
        self.workers = max(1, workers or default_workers())
        self.timeout_s = timeout_s
        if "forkserver" in mp.get_all_start_methods():
            forkserver = mp.get_context("forkserver")
            forkserver.set_forkserver_preload(["fan_sim.sweep.worker"])
            self._ctx: Any = forkserver
        else:
            self._ctx = mp.get_context("spawn")

    def threads_per_point(self) -> int:
        return max(1, default_workers() // self.workers)

    def run(self, tasks: Iterable[PointTask]) -> Iterator[PointResult]:
        pending = deque(tasks)
        running: list[_Running] = []
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    running.append(self._start(pending.popleft()))
                now = time.monotonic()
                deadline = min(r.started + self.timeout_s for r in running)
                wait([r.conn for r in running] + [r.process.sentinel for r in running],
                     timeout=max(0.0, deadline - now))
                for r in list(running):
                    result = self._poll(r)
                    if result is not None:
                        running.remove(r)
                        yield result
        finally:
            for r in running:  # interrupted (Ctrl-C, an error in the caller)
                self._kill(r)

    def _start(self, task: PointTask) -> _Running:
        receiver, sender = self._ctx.Pipe(duplex=False)
        process = self._ctx.Process(target=_child_main, args=(task, sender), daemon=True,
                                    name=f"fan-point-{task.point_id}")
        process.start()
        sender.close()  # the child holds the other end; EOF here means it died
        return _Running(task, process, receiver, time.monotonic())

    def _poll(self, r: _Running) -> PointResult | None:
        elapsed = time.monotonic() - r.started
        if r.conn.poll():
            try:
                result: PointResult = r.conn.recv()
            except (EOFError, OSError):
                r.process.join(5.0)
                return self._died(r, elapsed)
            r.process.join(5.0)
            r.conn.close()
            return result
        if not r.process.is_alive():
            r.process.join()
            return self._died(r, elapsed)
        if elapsed >= self.timeout_s:
            self._kill(r)
            return timed_out(r.task, self.timeout_s, elapsed)
        return None

    def _died(self, r: _Running, elapsed: float) -> PointResult:
        r.conn.close()
        code = r.process.exitcode
        how = (f"killed by signal {-code}" if code is not None and code < 0
               else f"exit code {code}")
        log = Path(r.task.run_dir) / "log.txt"
        return PointResult.failed(r.task, f"the point's process died ({how}); see {log}",
                                  elapsed)

    @staticmethod
    def _kill(r: _Running) -> None:
        if r.process.is_alive():
            r.process.kill()
        r.process.join(5.0)
        r.conn.close()

    def close(self) -> None:
        """Nothing to release: each point's process ends with the point."""


class RayExecutor:
    """Points as Ray tasks (see module doc). `address`: None starts a local Ray with
    `workers` CPUs (unless one is running in this process already); "auto" or
    "HOST:PORT" joins a cluster."""

    def __init__(self, address: str | None = None, workers: int | None = None,
                 timeout_s: float = 900.0) -> None:
        try:
            import ray
        except ImportError:
            raise ExecutorError(f"--ray needs Ray: {RAY_EXTRA}") from None
        self._ray = ray
        self.timeout_s = timeout_s
        self._started_here = False
        if not ray.is_initialized():
            self._init(address, workers)
            self._started_here = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = max(1, min(workers, cpus) if workers else cpus)
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_point)

    def _init(self, address: str | None, workers: int | None) -> None:
        ray = self._ray
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
        if address is None:
            # A local Ray: its workers import the same fan as this process (a source
            # checkout on sys.path first, as here, rather than an installed copy).
            root = str(Path(__file__).resolve().parents[2])
            kwargs["runtime_env"] = {"env_vars": {"PYTHONPATH": os.pathsep.join(
                p for p in (root, os.environ.get("PYTHONPATH")) if p)}}
            kwargs["num_cpus"] = workers or default_workers()
        try:
            # "local": a new Ray of our own, even where `ray start` left a cluster running.
            ray.init(address=address or "local", **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ExecutorError(
                f"cannot connect to a Ray cluster at {address!r}: {exc}; start one with "
                f"`ray start --head` (then --ray auto on that machine, or --ray "
                f"HEAD_IP:6379 elsewhere), or give --ray without an address for a local "
                f"Ray") from None

    def threads_per_point(self) -> int:
        return 1  # one CPU per task

    def run(self, tasks: Iterable[PointTask]) -> Iterator[PointResult]:
        ray = self._ray
        pending = deque(tasks)
        running: dict[Any, tuple[PointTask, float]] = {}
        try:
            while pending or running:
                while pending and len(running) < self.workers:
                    task = pending.popleft()
                    running[self._remote.remote(task)] = (task, time.monotonic())
                deadline = min(t0 for _, t0 in running.values()) + self.timeout_s
                ready, _ = ray.wait(list(running), num_returns=1,
                                    timeout=max(0.0, deadline - time.monotonic()))
                for ref in ready:
                    task, t0 = running.pop(ref)
                    yield self._get(ref, task, time.monotonic() - t0)
                now = time.monotonic()
                for ref, (task, t0) in list(running.items()):
                    if now - t0 >= self.timeout_s:
                        ray.cancel(ref, force=True)
                        del running[ref]
                        yield timed_out(task, self.timeout_s, now - t0)
        finally:
            for ref in running:
                ray.cancel(ref, force=True)

    def _get(self, ref: Any, task: PointTask, elapsed: float) -> PointResult:
        try:
            result: PointResult = self._ray.get(ref)
        except self._ray.exceptions.RayError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            return PointResult.failed(task, f"{type(exc).__name__}: {first}", elapsed)
        return result

    def close(self) -> None:
        if self._started_here:
            self._ray.shutdown()
            self._started_here = False
