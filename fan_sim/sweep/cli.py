"""`fan sweep`, `fan tune` and `fan plot`: the testbed's batch jobs.

    fan sweep SPEC [--out DIR] [--workers N | --ray [ADDRESS]] [--resume] [--retry-failed]
                   [--timeout S] [--duration S] [--record] [--no-plots] [--dry-run] [--quiet]
    fan tune SPEC [--out DIR] [--workers N | --ray [ADDRESS]] [--trials N] [--resume] [--quiet]
    fan plot DIR [--runs]

fan_sim/cli.py registers them with `add_commands` and dispatches with `handle`; bad input
raises `SweepError` (exit 2 there, one message, no traceback).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fan_sim.sweep.spec import SweepError, SweepSpec

if TYPE_CHECKING:
    from fan_sim.sweep.executor import Executor

COMMANDS = ("sweep", "tune", "plot")
SWEEP_EXTRA = 'pip install -e ".[sweep]"'


def add_commands(sub: argparse._SubParsersAction[Any]) -> None:
    sweep = sub.add_parser("sweep", help="run a sweep of scenarios (a grid or random samples "
                                         "over scenario fields) and plot it")
    sweep.add_argument("spec", type=Path, help="sweep file (.toml), e.g. sweeps/occlusion.toml")
    sweep.add_argument("--out", type=Path, default=None,
                       help="sweep folder (default: runs/sweeps/<name>/)")
    _executor_arguments(sweep)
    sweep.add_argument("--resume", action="store_true",
                       help="run only the points the folder's table does not have yet")
    sweep.add_argument("--retry-failed", action="store_true",
                       help="with --resume: run the failed points again too")
    sweep.add_argument("--timeout", type=float, default=None, metavar="S",
                       help="wall seconds per point before it is killed (default: the spec's)")
    sweep.add_argument("--duration", type=float, default=None, metavar="S",
                       help="simulated seconds each point follows (overrides the spec's; "
                            "changes the point ids)")
    sweep.add_argument("--record", action="store_true",
                       help="write each point's rerun recording.rrd (default: the spec's)")
    sweep.add_argument("--no-plots", action="store_true", help="write the table only")
    sweep.add_argument("--dry-run", action="store_true",
                       help="list the points and their ids; run nothing")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")

    tune = sub.add_parser("tune", help="tune servo gains over scenarios with Optuna")
    tune.add_argument("spec", type=Path, help="tune file (.toml), e.g. sweeps/tune_servo.toml")
    tune.add_argument("--out", type=Path, default=None,
                      help="tune folder (default: runs/tune/<name>/)")
    _executor_arguments(tune)
    tune.add_argument("--trials", type=int, default=None, metavar="N",
                      help="trials per controller variant (default: the spec's)")
    tune.add_argument("--resume", action="store_true",
                      help="continue the studies stored in the folder's study.db")
    tune.add_argument("--quiet", action="store_true", help="no progress bar")

    plot = sub.add_parser("plot", help="plot a run, a sweep or a tuning study folder")
    plot.add_argument("dir", type=Path, help="a run folder (runs/...), a sweep or a tune folder")
    plot.add_argument("--runs", action="store_true",
                      help="for a sweep: also plot every point's run")


def _executor_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="points run at once (default: the number of cores; with --ray: "
                             "the cluster's CPUs)")
    parser.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                        help="run the points as Ray tasks: without ADDRESS on a local Ray; "
                             "'auto' or HOST:6379 on a cluster (`ray start --head`); needs "
                             'pip install -e ".[ray]"')


def handle(args: argparse.Namespace) -> int:
    if args.command == "sweep":
        return _cmd_sweep(args)
    if args.command == "tune":
        return _cmd_tune(args)
    return _cmd_plot(args)


def _require(modules: tuple[str, ...], extra: str) -> None:
    missing = []
    for name in modules:
        try:
            __import__(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise SweepError(f"this command needs {', '.join(missing)}: pip install -e \".[{extra}]\"")


def make_executor(args: argparse.Namespace, timeout_s: float) -> Executor:
    from fan_sim.sweep.executor import ExecutorError, LocalExecutor, RayExecutor

    if args.workers is not None and args.workers < 1:
        raise SweepError(f"--workers must be >= 1, got {args.workers}")
    if args.ray is None:
        return LocalExecutor(args.workers, timeout_s)
    try:
        return RayExecutor(None if args.ray == "local" else args.ray, args.workers, timeout_s)
    except ExecutorError as exc:
        raise SweepError(str(exc)) from None


def _cmd_sweep(args: argparse.Namespace) -> int:
    from fan_sim.sweep.engine import run_sweep
    from fan_sim.sweep.spec import load_sweep

    _require(("pandas", "pyarrow") + (() if args.no_plots else ("matplotlib",)), "sweep")
    spec = load_sweep(args.spec)
    spec = _override(spec, args)
    if args.retry_failed and not args.resume:
        raise SweepError("--retry-failed goes with --resume")
    points = spec.points()
    if args.dry_run:
        for p in points:
            shown = ", ".join(f"{k} = {v}" for k, v in p.params.items())
            print(f"{p.index:4d}  {p.point_id}  {p.base}  {shown}")
        print(f"{len(points)} points")
        return 0
    out = args.out or Path("runs") / "sweeps" / spec.sweep.name
    executor = make_executor(args, spec.sweep.timeout_s)
    try:
        outcome = run_sweep(spec, out, executor, resume=args.resume,
                            retry_failed=args.retry_failed, progress=not args.quiet,
                            after=None if args.no_plots else _plot_after)
    except KeyboardInterrupt:
        print(f"fan: interrupted; the finished points are in {out}/results.jsonl: "
              f"`fan sweep {args.spec} --resume{_out_flag(args)}` runs the rest")
        raise
    finally:
        executor.close()
    print(f"{outcome.total} points: {outcome.ran} run now, {outcome.skipped} done before, "
          f"{outcome.failed} failed")
    print(f"results in {out}/ (results.parquet, results.csv"
          + ("" if args.no_plots else ", index.md with the plots") + ")")
    return 0 if outcome.failed == 0 else 1


def _plot_after(spec: SweepSpec, out: Path) -> None:
    from fan_sim.plot.sweep import plot_sweep

    plot_sweep(out, runs=spec.plots.runs)


def _out_flag(args: argparse.Namespace) -> str:
    return f" --out {args.out}" if args.out else ""


def _override(spec: SweepSpec, args: argparse.Namespace) -> SweepSpec:
    update: dict[str, object] = {}
    if args.timeout is not None:
        if args.timeout <= 0:
            raise SweepError(f"--timeout must be > 0 seconds, got {args.timeout}")
        update["timeout_s"] = args.timeout
    if args.duration is not None:
        if args.duration <= 0:
            raise SweepError(f"--duration must be > 0 seconds, got {args.duration}")
        update["duration_s"] = args.duration
    if args.record:
        update["record"] = True
    if not update:
        return spec
    return spec.model_copy(update={"sweep": spec.sweep.model_copy(update=update)})


def _cmd_tune(args: argparse.Namespace) -> int:
    from fan_sim.tune import load_tune, run_tune

    _require(("optuna", "pandas", "pyarrow", "matplotlib"), "tune,sweep")
    spec = load_tune(args.spec)
    if args.trials is not None:
        if args.trials < 1:
            raise SweepError(f"--trials must be >= 1, got {args.trials}")
        spec = spec.model_copy(update={"tune": spec.tune.model_copy(
            update={"trials": args.trials})})
    out = args.out or Path("runs") / "tune" / spec.tune.name
    executor = make_executor(args, spec.tune.timeout_s)
    try:
        report = run_tune(spec, out, executor, resume=args.resume, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"fan: interrupted; the studies are stored in {out}/study.db: "
              f"`fan tune {args.spec} --resume{_out_flag(args)}` continues them")
        raise
    finally:
        executor.close()
    print(report.read_text(encoding="utf-8"))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from fan_sim.plot import PlotError, plot_path

    try:
        written = plot_path(args.dir, runs=args.runs)
    except PlotError as exc:
        raise SweepError(str(exc)) from None
    for path in written:
        print(path)
    return 0
