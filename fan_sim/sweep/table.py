"""The results table of a sweep: one row per point, kept as points finish.

`results.jsonl` is the journal: one JSON line per finished point, appended and flushed
as it finishes, so an interrupted sweep keeps every point it finished (a torn last line
is ignored) and `--resume` knows which points are done. `results.parquet` and
`results.csv` are written from it (atomically, after each point and at the end; `fan
plot` writes them again from it) with the columns, in this order:

    index, point_id, base, <one column per axis>, seed, controller, status, error,
    run_dir, elapsed_s, node, <every scalar summary metric>

Nested summary values are flattened: a table of scalars one level (`follower_states.
follow`; a state the follower never entered counts 0), and the occlusion list into
`occlusions_n` (occlusions that ended), `occlusions_not_reacquired`,
`reacquired_after_max_s` (the longest time from an occlusion's end to the target's
re-detection; empty when one was never reacquired) and `reacquired_after_mean_s` (over the
reacquired ones).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from fan_sim.sweep.spec import SEED_PATH, Point
from fan_sim.sweep.worker import PointResult

JOURNAL = "results.jsonl"
PARQUET = "results.parquet"
CSV = "results.csv"
FIXED = ("index", "point_id", "base")
STATUS = ("seed", "controller", "status", "error", "run_dir", "elapsed_s", "node")
TEXT = ("point_id", "base", "controller", "status", "error", "run_dir", "node")
# Columns that vary from run to run of the same spec (the wall clock, the machine).
NONDETERMINISTIC = ("elapsed_s", "node", "run_dir", "wall_time_s", "real_time_factor")

COUNTED = "follower_states"  # frames per follower state: absent means none

Scalar = bool | int | float | str | None


def _is_scalar(v: Any) -> bool:
    return v is None or isinstance(v, (bool, int, float, str))


def occlusion_columns(occlusions: list[dict[str, Any]]) -> dict[str, Scalar]:
    ended = [o for o in occlusions if isinstance(o, dict) and o.get("end_s") is not None]
    times = [float(o["reacquired_after_s"]) for o in ended
             if o.get("reacquired_after_s") is not None]
    never = len(ended) - len(times)
    return {
        "occlusions_n": len(ended),
        "occlusions_not_reacquired": never,
        # The worst case: unknown (infinite) when an occlusion was never reacquired.
        "reacquired_after_max_s": max(times) if times and not never else None,
        "reacquired_after_mean_s": sum(times) / len(times) if times else None,
    }


def flatten_summary(summary: dict[str, Any]) -> dict[str, Scalar]:
    """Every scalar of a summary as a column (see module doc)."""
    out: dict[str, Scalar] = {}
    for key, value in summary.items():
        if _is_scalar(value):
            out[key] = value
        elif key == "occlusions" and isinstance(value, list):
            out.update(occlusion_columns(value))
        elif isinstance(value, dict):
            out.update({f"{key}.{k}": v for k, v in value.items() if _is_scalar(v)})
    return out


def cell(value: Any) -> Scalar:
    """A parameter value as a table cell: lists (points, ranges) as their JSON text."""
    return value if _is_scalar(value) else json.dumps(value)


class PointLike(Protocol):
    @property
    def index(self) -> int: ...
    @property
    def point_id(self) -> str: ...
    @property
    def base(self) -> str: ...
    @property
    def params(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class PointRef:
    """A point as the sweep's manifest lists it (no scenario: enough for the table)."""

    index: int
    point_id: str
    base: str
    params: dict[str, Any]


class ResultsTable:
    """The journal of a sweep's folder and the tables written from it (see module doc)."""

    @classmethod
    def from_manifest(cls, out_dir: Path, manifest: dict[str, Any]) -> ResultsTable:
        """The table of a sweep folder as its manifest (sweep.json) describes the points."""
        points = [PointRef(int(p["index"]), str(p["point_id"]), str(p["base"]),
                           dict(p.get("params", {}))) for p in manifest.get("points", [])]
        return cls(out_dir, points, list(manifest.get("axes", [])))

    def __init__(self, out_dir: Path, points: Sequence[PointLike],
                 axis_paths: list[str]) -> None:
        self.out_dir = out_dir
        self.points = points
        self.axis_paths = [p for p in axis_paths if p != SEED_PATH]
        self.journal = out_dir / JOURNAL
        self.records = read_journal(self.journal)
        _end_with_newline(self.journal)

    def done(self, point_id: str, retry_failed: bool = False) -> bool:
        rec = self.records.get(point_id)
        return rec is not None and (rec["status"] == "ok" or not retry_failed)

    def add(self, point: Point, result: PointResult) -> None:
        record = {
            "point_id": point.point_id, "index": point.index, "base": point.base,
            "params": point.params, "seed": point.scenario.scenario.seed,
            "controller": point.scenario.servo.kind, "status": result.status,
            "error": result.error, "run_dir": result.run_dir,
            "elapsed_s": result.elapsed_s, "node": result.node, "summary": result.summary,
        }
        line = json.dumps(record, default=str) + "\n"
        with open(self.journal, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        self.records[point.point_id] = record

    def rows(self) -> list[dict[str, Scalar]]:
        """The table's rows: the spec's points that have a result, in the spec's order."""
        rows = []
        for p in self.points:
            rec = self.records.get(p.point_id)
            if rec is None:
                continue
            row: dict[str, Scalar] = {"index": p.index, "point_id": p.point_id, "base": p.base}
            row.update({path: cell(p.params.get(path)) for path in self.axis_paths})
            row.update({k: cell(rec.get(k)) for k in STATUS})
            metrics = flatten_summary(rec.get("summary") or {})
            row.update({k: v for k, v in metrics.items() if k not in row and k != "scenario"})
            rows.append(row)
        # A state the follower never entered is 0 frames in it, not unknown.
        states = {k for row in rows for k in row if k.startswith(f"{COUNTED}.")}
        for row, rec in zip(rows, (self.records[str(r["point_id"])] for r in rows),
                            strict=True):
            if rec.get("summary"):
                for k in states:
                    row.setdefault(k, 0)
        return rows

    def counts(self) -> tuple[int, int]:
        """(points with a result, of which failed), over the spec's points."""
        recs = [self.records[p.point_id] for p in self.points if p.point_id in self.records]
        return len(recs), sum(1 for r in recs if r["status"] != "ok")

    def write(self) -> tuple[Path, Path]:
        """Write results.parquet and results.csv (each replaced whole, never half-written)."""
        frame = to_frame(self.rows())
        parquet, csv = self.out_dir / PARQUET, self.out_dir / CSV
        _atomic(parquet, lambda tmp: frame.to_parquet(tmp, index=False))
        _atomic(csv, lambda tmp: frame.to_csv(tmp, index=False))
        return parquet, csv


def to_frame(rows: Iterable[dict[str, Scalar]]) -> Any:
    """A pandas DataFrame of rows whose keys may differ: columns in first-seen order."""
    import pandas as pd

    rows = list(rows)
    columns: dict[str, None] = {}
    for row in rows:
        columns.update(dict.fromkeys(row))
    frame = pd.DataFrame.from_records(rows, columns=list(columns))
    # Stable column types whatever the mix of rows (a metric no row has yet is numeric).
    for name in frame.columns:
        values = frame[name].dropna()
        if len(values) and all(isinstance(v, bool) for v in values):
            frame[name] = frame[name].astype("boolean")
        elif name not in TEXT and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                      for v in values):
            frame[name] = pd.to_numeric(frame[name], errors="coerce").astype(
                "int64" if len(values) == len(frame) and all(
                    isinstance(v, int) for v in values) else "float64")
    return frame


def read_journal(path: Path) -> dict[str, dict[str, Any]]:
    """point_id -> its last record; a line torn by an interruption is skipped."""
    records: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return records
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and "point_id" in rec and "status" in rec:
            records[rec["point_id"]] = rec
    return records


def _end_with_newline(path: Path) -> None:
    """After an interruption tore the last line, start the next record on a line of its own."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as f:
        f.seek(-1, os.SEEK_END)
        if f.read(1) != b"\n":
            f.write(b"\n")


def _atomic(path: Path, write: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    tmp.replace(path)
