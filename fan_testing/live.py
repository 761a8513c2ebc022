"""The live follower against `fan sim`, for the tests and the benchmarks.

`late_brick_scenario` writes live_click with the brick's first push at 12 s after arming
instead of 6 s: on the wall clock the follower's take-off and query encoding take a
machine-dependent time, and a brick pushed before the reference frame is not where it was
clicked. `run_live_follower` runs `fan run --vehicle mavlink --camera ...` as its own
process, as a user would.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from fan_sim.scenario import resolve_scenario_path

_REPO = Path(__file__).resolve().parents[1]  # the subprocess runs where the tests run


def late_brick_scenario(folder: Path) -> Path:
    """live_click with the brick's first push at 12 s, written into `folder`."""
    text = resolve_scenario_path("live_click").read_text()
    if "first_s = 6.0" not in text:
        raise ValueError("scenarios/live_click.toml no longer has first_s = 6.0; update "
                         "fan_testing.live.late_brick_scenario")
    path = folder / "live_click_late.toml"
    path.write_text(text.replace("first_s = 6.0", "first_s = 12.0"))
    return path


def run_live_follower(scenario: Path, connect: str, camera: Path, out: Path,
                      duration_s: float = 20.0, timeout_s: float = 300.0
                      ) -> subprocess.CompletedProcess[str]:
    """`fan run SCENARIO --vehicle mavlink --connect CONNECT --camera CAMERA` (a process)."""
    return subprocess.run(
        [sys.executable, "-m", "fan_sim.cli", "run", str(scenario), "--vehicle", "mavlink",
         "--connect", connect, "--camera", str(camera), "--duration", str(duration_s),
         "--out", str(out), "--quiet"],
        cwd=_REPO, capture_output=True, text=True, timeout=timeout_s,
        env={**os.environ, "PYTHONWARNINGS": "ignore"})
