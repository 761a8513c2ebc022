"""Per-frame trace of a closed-loop run: what the plots of a run are drawn from.

`TraceRecorder` observes the loop: `on_frame(sim, step, vehicle_pose)` once per processed
frame appends one row (the follower's and the target's positions, the target's
occlusion and visibility, the follower's state, servo error, command and the tracker's
confidence) to typed column arrays, and `write(path)` stores them as `trace.parquet`
in the run folder. A row is ~25 numbers: an hour at 30 Hz is a few MB, so memory stays
bounded without streaming.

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

    def __init__(self, target: str, metadata: dict[str, Any] | None = None) -> None:
        self.target = target
        self.metadata = {"target": target, **(metadata or {})}
        self._floats = {name: array("d") for name in FLOAT_COLUMNS}
        self._states = array("b")

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> TraceRecorder:
        """A recorder for the scenario's followed target, with its obstacles' footprints."""
        tunnels = [{"name": t.name, "x": t.position[0], "y": t.position[1],
                    "yaw_deg": t.yaw_deg, "length_m": t.length_m,
                    "width_m": t.inner_width_m + 2 * t.wall_m} for t in scenario.tunnels]
        distractors = [{"name": d.name, "x": d.position[0], "y": d.position[1]}
                       for d in scenario.distractors]
        return cls(scenario.target_name, {
            "scenario": scenario.scenario.name, "controller": scenario.servo.kind,
            "camera_rate_hz": scenario.camera.rate_hz, "tunnels": tunnels,
            "distractors": distractors})

    def __len__(self) -> int:
        return len(self._states)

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

    def columns(self) -> dict[str, np.ndarray]:
        """The rows so far, column by column (`state` as strings)."""
        # Copies: a numpy view would pin the arrays' buffers and block further appends.
        out = {k: np.array(a, dtype=np.float64) for k, a in self._floats.items()}
        out["state"] = np.array(STATES, dtype=object)[np.array(self._states, dtype=np.int64)]
        return out

    def write(self, path: Path) -> Path:
        """Write the trace as Parquet (atomically: a partial file never replaces a good one)."""
        import pyarrow as pa  # rerun-sdk depends on pyarrow, so the base install has it
        import pyarrow.parquet as pq

        cols = self.columns()
        table = pa.table({k: pa.array(v) for k, v in cols.items()})
        table = table.replace_schema_metadata({METADATA_KEY: json.dumps(self.metadata)})
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(table, tmp)
        tmp.replace(path)
        return path


def read_trace(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns and metadata of a trace written by `TraceRecorder.write`."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    columns = {name: table.column(name).to_numpy(zero_copy_only=False)
               for name in table.column_names}
    return columns, json.loads(meta.get(METADATA_KEY, b"{}"))
