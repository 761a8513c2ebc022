"""Sweep throughput and per-point overhead (prints figures, asserts nothing).

    python benchmarks/bench_sweep.py [--points N] [--duration S] [--no-ray]

Runs the same N-point sweep (the rc_car scenario, following for S simulated seconds, one
point per seed: the same work N times) with the local process pool at 1 and 2 workers and
with a local Ray at 1 and 2 CPUs, and prints points per minute. The overhead per point is
the 1-worker sweep's wall time per point against the same run done bare (medians of
rounds that alternate the three, as the load of a shared machine drifts):

- `fan run` in a fresh process (what a user would otherwise script: interpreter, imports,
  run, summary), and
- `run_scenario` alone in an already-started process (the run's own compute; the
  strictest baseline).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import fan_sim  # noqa: E402,F401 - sets MUJOCO_GL before mujoco loads
from fan_sim.runner import RunOptions, run_scenario  # noqa: E402
from fan_sim.scenario import load_scenario  # noqa: E402
from fan_sim.sweep.engine import run_sweep  # noqa: E402
from fan_sim.sweep.executor import LocalExecutor, RayExecutor  # noqa: E402
from fan_sim.sweep.spec import parse_sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def spec_for(points: int, duration: float) -> object:
    return parse_sweep({"sweep": {"name": "bench", "scenarios": ["rc_car"],
                                  "duration_s": duration, "timeout_s": 600.0},
                        "axes": {"scenario.seed": list(range(points))}}, "<bench>")


def bare_fan_run(duration: float, tmp: Path, repeats: int) -> float:
    """Median wall seconds of `fan run` in a fresh process."""
    times = []
    for i in range(repeats):
        out = tmp / f"bare-{i}"
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "fan_sim.cli", "run", "rc_car", "--duration",
                        str(duration), "--no-record", "--quiet", "--out", str(out)],
                       cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def bare_in_process(duration: float, tmp: Path, repeats: int) -> float:
    """Median wall seconds of run_scenario in this (warm) process."""
    scenario = load_scenario("rc_car")
    times = []
    for i in range(max(repeats, 1)):
        started = time.perf_counter()
        run_scenario(scenario, tmp / f"inproc-{i}",
                     RunOptions(duration_s=duration, record=False, progress=False))
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def timed_sweep(spec: object, executor: object, out: Path) -> float:
    started = time.perf_counter()
    outcome = run_sweep(spec, out, executor, progress=False)  # type: ignore[arg-type]
    elapsed = time.perf_counter() - started
    if outcome.failed:
        raise SystemExit(f"{outcome.failed} point(s) failed; see {out}/results.csv")
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=4)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=3,
                        help="alternations of the baselines and the 1-worker sweep")
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args()
    n = args.points
    spec = spec_for(n, args.duration)
    print(f"sweep benchmark: rc_car, {args.duration:g} s of following per point, {n} points, "
          f"{os.cpu_count()} CPUs (a shared machine: figures are noisy)")
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        # A forkserver starts with the first sweep, and the first run in a process warms
        # its caches: both outside the timings.
        timed_sweep(spec_for(1, 1.0), LocalExecutor(1), tmp / "warm")
        bare_in_process(1.0, tmp / "warm-inproc", repeats=0)
        # The machine's load drifts: the baselines and the 1-worker sweep are measured in
        # alternation, and the medians compared.
        fan_runs, inprocs, one_worker = [], [], []
        for r in range(args.rounds):
            fan_runs.append(bare_fan_run(args.duration, tmp / f"r{r}", repeats=1))
            inprocs.append(bare_in_process(args.duration, tmp / f"r{r}", repeats=1))
            one_worker.append(timed_sweep(spec, LocalExecutor(1), tmp / f"local-1-{r}"))
        fan_run, inproc = statistics.median(fan_runs), statistics.median(inprocs)
        print(f"  bare fan run (fresh process)      {fan_run:6.2f} s per run")
        print(f"  bare run_scenario (warm process)  {inproc:6.2f} s per run")
        rows = [("local pool, 1 worker(s)", 1, statistics.median(one_worker))]
        rows.append(("local pool, 2 worker(s)", 2,
                     timed_sweep(spec, LocalExecutor(2), tmp / "local-2")))
        if not args.no_ray:
            try:
                import ray
            except ImportError:
                print('  (Ray not installed: pip install -e ".[ray]")')
            else:
                for workers in (1, 2):
                    started = time.perf_counter()
                    ray.init(address="local", num_cpus=workers, include_dashboard=False,
                             log_to_driver=False,
                             configure_logging=False,
                             runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
                    boot = time.perf_counter() - started
                    try:
                        wall = timed_sweep(spec, RayExecutor(timeout_s=600.0),
                                           tmp / f"ray-{workers}")
                    finally:
                        ray.shutdown()
                    rows.append((f"local Ray, {workers} CPU(s) (+{boot:.1f} s start)",
                                 workers, wall))
        print(f"  {'executor':44s} {'points/min':>10s} {'s/point':>8s} {'vs 1 worker':>11s}")
        base: dict[str, float] = {}
        for name, workers, wall in rows:
            kind = name.split(",")[0]
            per_point = wall / n
            if workers == 1:
                base[kind] = wall
            speedup = base.get(kind, wall) / wall
            print(f"  {name:44s} {60 * n / wall:10.2f} {per_point:8.2f} {speedup:10.2f}x")
        one = rows[0][2] / n
        print("  overhead per point, 1-worker local pool against a bare run of the same "
              "scenario:")
        print(f"    vs fan run in a fresh process:   {100 * (one - fan_run) / fan_run:+6.1f} %")
        print(f"    vs run_scenario, warm process:   {100 * (one - inproc) / inproc:+6.1f} %"
              f"   (target <= 10 %)")


if __name__ == "__main__":
    main()
