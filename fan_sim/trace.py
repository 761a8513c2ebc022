"""Per-frame trace of a closed-loop run: what the plots of a run are drawn from.

`TraceRecorder` observes the loop: `on_frame(sim, step, vehicle_pose)` once per processed
frame appends one row (the follower's and the target's positions, the target's
occlusion and visibility, the follower's state, servo error, command and the tracker's
confidence) to typed column arrays, and `write(path)` stores them as `trace.parquet`
in the run folder. Given the file's path up front, the recorder streams: every
`row_group_rows` rows go to the file (still `trace.parquet.tmp`) as one Parquet row group
and leave memory, so a run of any length keeps at most one row group (~150 bytes a row)
in memory; `write` adds the last rows and moves the file into place.

The Parquet file's metadata (key b"fan") holds what the plots need besides the rows:
the followed target's name and the tunnels' and distractors' footprints.
"""

from __future__ import annotations

import json
import math
from array import array
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fan_core.follower import FollowerState, FollowerStep
from fan_core.types import Pose

if TYPE_CHECKING:
    from fan_sim.scenario import Scenario
    from fan_sim.world import SimFrame

TRACE_FILE = "trace.parquet"
METADATA_KEY = b"fan"
# ~34 s at 30 Hz, ~150 KB in memory at most; the first goes out within a soak's first
# minute, so the Parquet writer's own buffers (~7 MB) are not read as growth later.
ROW_GROUP_ROWS = 1024

# Float columns in file order; `state` (a string) is stored beside them.
FLOAT_COLUMNS = (
    "t",
    "vehicle_x", "vehicle_y", "vehicle_z",
    "target_x", "target_y", "target_z",
    "target_occluded", "target_in_view", "target_pixels",
    "tracking_error_m",
    "servo_error_x", "servo_error_y",
    "command_vx", "command_vy", "command_vz",
    "target_px_u", "target_px_v",
    "confidence",
)
STATES = tuple(s.value for s in FollowerState)


class TraceRecorder:
    """Collects one row per frame of the followed target `target` (see module doc)."""

    def __init__(self, target: str, metadata: dict[str, Any] | None = None,
                 path: Path | None = None, row_group_rows: int = ROW_GROUP_ROWS) -> None:
        if row_group_rows < 1:
            raise ValueError(f"TraceRecorder: row_group_rows must be >= 1, got {row_group_rows}")
        self.target = target
        self.metadata = {"target": target, **(metadata or {})}
        self.path = path
        self.row_group_rows = row_group_rows
        self._floats = {name: array("d") for name in FLOAT_COLUMNS}
        self._states = array("b")
        self._writer: Any = None  # a pyarrow ParquetWriter on path.tmp while streaming
        self._written = 0
        self._finished = False  # the streamed file is in place; later writes keep it
        if path is not None:
            # Opened now, not when the first row group goes out 2 minutes into a run:
            # pyarrow's first conversion imports pandas (~50 MB of RSS) and the Parquet
            # writer sets up its buffers (~17 MB), a step that reads as a leak mid-run.
            import pyarrow.parquet as pq

            self._writer = pq.ParquetWriter(_tmp(path), self._table().schema)

    @classmethod
    def for_scenario(cls, scenario: Scenario, path: Path | None = None) -> TraceRecorder:
        """A recorder for the scenario's followed target, with its obstacles' footprints."""
        tunnels = [{"name": t.name, "x": t.position[0], "y": t.position[1],
                    "yaw_deg": t.yaw_deg, "length_m": t.length_m,
                    "width_m": t.outer_width_m} for t in scenario.tunnels]
        distractors = [{"name": d.name, "x": d.position[0], "y": d.position[1]}
                       for d in scenario.distractors]
        return cls(scenario.target_name, {
            "scenario": scenario.scenario.name, "controller": scenario.servo.kind,
            "camera_rate_hz": scenario.camera.rate_hz, "tunnels": tunnels,
            "distractors": distractors}, path=path)

    def __len__(self) -> int:
        return self._written + len(self._states)

    def on_frame(self, sim: SimFrame, step: FollowerStep, vehicle_pose: Pose) -> None:
        truth = sim.truth_of(self.target)
        v, g = vehicle_pose.position, truth.pose.position
        error, command = step.error, step.command
        target = step.perception.target if step.perception is not None else None
        pixel = step.target_pixel
        nan = math.nan
        row = (
            sim.frame.timestamp,
            v[0], v[1], v[2], g[0], g[1], g[2],
            float(truth.occluded), float(truth.in_view),
            float(truth.pixel_count) if truth.pixel_count is not None else nan,
            math.hypot(v[0] - g[0], v[1] - g[1]),
            error[0] if error is not None else nan, error[1] if error is not None else nan,
            *(command.velocity[:3] if command is not None else (nan, nan, nan)),
            *(pixel if pixel is not None else (nan, nan)),
            float(target.scores[0]) if target is not None and len(target) else nan,
        )
        for name, value in zip(FLOAT_COLUMNS, row, strict=True):
            self._floats[name].append(float(value))
        self._states.append(STATES.index(step.state.value))
        if self.path is not None and len(self._states) >= self.row_group_rows:
            self._flush_row_group()

    def columns(self) -> dict[str, np.ndarray]:
        """The rows held in memory (those not yet streamed), column by column (`state` as
        strings)."""
        # Copies: a numpy view would pin the arrays' buffers and block further appends.
        out = {k: np.array(a, dtype=np.float64) for k, a in self._floats.items()}
        out["state"] = np.array(STATES, dtype=object)[np.array(self._states, dtype=np.int64)]
        return out

    def _table(self) -> Any:
        import pyarrow as pa  # rerun-sdk depends on pyarrow, so the base install has it

        columns = self.columns()
        schema = pa.schema([*((name, pa.float64()) for name in FLOAT_COLUMNS),
                            ("state", pa.string())],
                           metadata={METADATA_KEY: json.dumps(self.metadata)})
        return pa.Table.from_arrays([pa.array(columns[f.name], type=f.type) for f in schema],
                                    schema=schema)

    def _flush_row_group(self) -> None:
        """Move the rows in memory to the file being streamed, as one row group."""
        assert self._writer is not None
        self._writer.write_table(self._table())
        self._written += len(self._states)
        self._floats = {name: array("d") for name in FLOAT_COLUMNS}
        self._states = array("b")

    def write(self, path: Path | None = None) -> Path:
        """Write the trace as Parquet to `path` (default: the streaming path), atomically:
        a partial file never replaces a good one. Streamed row groups end up there too;
        once the streamed file is in place, writing it again changes nothing."""
        import pyarrow.parquet as pq

        path = path if path is not None else self.path
        if path is None:
            raise ValueError("TraceRecorder.write: no path given and none to stream to")
        if self._writer is not None and path != self.path:
            raise ValueError(f"TraceRecorder.write: rows already stream to {self.path}, "
                             f"not {path}")
        if self._finished and path == self.path:
            return path
        if self._writer is None:
            pq.write_table(self._table(), _tmp(path))
        else:
            if len(self._states):
                self._flush_row_group()
            self._writer.close()
        _tmp(path).replace(path)
        self._finished = path == self.path
        return path


def _tmp(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def read_trace(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns and metadata of a trace written by `TraceRecorder.write`."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    columns = {name: table.column(name).to_numpy(zero_copy_only=False)
               for name in table.column_names}
    return columns, json.loads(meta.get(METADATA_KEY, b"{}"))
