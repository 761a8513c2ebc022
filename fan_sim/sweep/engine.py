"""Run a sweep: expand the spec, skip what is done, run the rest, keep the table, plot.

The sweep's folder:

    spec.toml          the sweep file as given (the last one run here)
    sweep.json         the points (index, id, base scenario, axis values)
    results.jsonl      the journal, one line per finished point (see table.py)
    results.parquet    the results table, also as results.csv
    points/<id>/       each point's run folder: summary.json, trace.parquet, log.txt,
                       point.json (and recording.rrd with record = true)
    plots/, index.md   the plots and the page that lists them with the table
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from fan_sim.sweep.executor import Executor
from fan_sim.sweep.spec import Point, SweepError, SweepSpec
from fan_sim.sweep.table import JOURNAL, ResultsTable
from fan_sim.sweep.worker import PointTask

MANIFEST = "sweep.json"
POINTS_DIR = "points"


@dataclass(frozen=True)
class SweepOutcome:
    out_dir: Path
    total: int  # points in the spec
    ran: int  # points run this time
    skipped: int  # points already done (--resume)
    failed: int  # points of the table that failed (this time or before)
    table: Path | None  # results.parquet


def check_out_dir(out: Path, resume: bool) -> None:
    """A new sweep never writes over another's results; --resume needs a sweep folder."""
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out} is a file, not a folder; give a folder path")
    is_sweep = (out / MANIFEST).is_file() or (out / JOURNAL).is_file()
    if resume and not is_sweep:
        raise SweepError(f"--resume: {out} holds no sweep (no {MANIFEST}); run without "
                         f"--resume to start one there")
    if not resume and is_sweep:
        raise SweepError(f"{out} already holds a sweep; pass --resume to run only the points "
                         f"not yet done, or --out NEW_FOLDER for a fresh sweep")
    if not resume and out.is_dir() and any(out.iterdir()):
        raise SweepError(f"--out {out} is not empty and holds no sweep; give an empty or "
                         f"new folder")


def run_sweep(spec: SweepSpec, out: Path, executor: Executor, *, resume: bool = False,
              retry_failed: bool = False, progress: bool = True,
              after: Callable[[SweepSpec, Path], None] | None = None) -> SweepOutcome:
    """Run the points of `spec` not yet in `out`'s table; `after(spec, out)` (the plots)
    runs once the table is written, even when some points failed."""
    check_out_dir(out, resume)
    points = spec.points()
    out.mkdir(parents=True, exist_ok=True)
    _write_manifest(spec, points, out)
    table = ResultsTable(out, points, spec.axis_paths)
    todo = [p for p in points if not table.done(p.point_id, retry_failed)]
    by_id = {p.point_id: p for p in todo}
    threads = executor.threads_per_point()
    tasks = [PointTask.for_scenario(
        p.point_id, p.scenario, out / POINTS_DIR / p.point_id, params=p.params,
        record=spec.sweep.record, image_every=spec.sweep.image_every, land=spec.sweep.land,
        threads=threads) for p in todo]
    done_before, failed_before = table.counts()
    bar = tqdm(total=len(points), initial=done_before, unit="pt", desc=spec.sweep.name,
               disable=not progress, dynamic_ncols=True)
    failed, ran = failed_before, 0
    bar.set_postfix(failed=failed, refresh=False)
    try:
        for result in executor.run(tasks):
            point = by_id[result.point_id]
            table.add(point, result)
            ran += 1
            if result.status != "ok":
                failed += 1
                bar.write(f"point {point.index} ({_describe(point)}) failed: {result.error}")
            table.write()
            bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
    finally:
        bar.close()
        written = table.write()[0] if table.records else None
    if after is not None and written is not None:
        after(spec, out)
    return SweepOutcome(out, len(points), ran, len(points) - len(todo), failed, written)


def _describe(point: Point) -> str:
    shown = ", ".join(f"{k} = {v}" for k, v in point.params.items())
    return f"{point.base}{': ' + shown if shown else ''}"


def _write_manifest(spec: SweepSpec, points: list[Point], out: Path) -> None:
    if spec.source is not None:
        (out / "spec.toml").write_text(spec.source.read_text(encoding="utf-8"))
    manifest = {
        "name": spec.sweep.name,
        "description": spec.sweep.description,
        "spec": str(spec.source) if spec.source else None,
        "axes": spec.axis_paths,
        "plots": spec.plots.model_dump(),
        "points": [{"index": p.index, "point_id": p.point_id, "base": p.base,
                    "params": p.params} for p in points],
    }
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2, default=str) + "\n")


def load_manifest(out: Path) -> dict[str, object]:
    path = out / MANIFEST
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SweepError(f"{out}: no readable {MANIFEST} ({exc}); is this a sweep folder?"
                         ) from None
    if not isinstance(data, dict):
        raise SweepError(f"{path}: not a sweep manifest")
    return data
