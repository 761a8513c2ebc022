"""The hardware path's following figures: the live follower against `fan sim` with PX4,
beside the same scenario flown by `fan run --vehicle px4` (one process, lockstep).

Prints, does not assert. Needs a PX4 SITL build (PX4_BUILD_DIR, docs/px4.md) and the
stream extra (`pip install 'fan[stream]'`). Each live run is three processes on the
wall clock (fan sim + PX4, the live follower): about 45 s.

    PX4_BUILD_DIR=... python benchmarks/bench_live.py [--runs 2] [--duration 20]

The scenario is live_click with the brick's first push at 12 s after arming instead of
6 s (on the wall clock the follower's take-off and query encoding take a
machine-dependent time, and a brick pushed before the reference frame is not where it
was clicked). Metrics are scored on ground truth: `fan sim`'s summary for the live runs,
`fan run`'s for the lockstep one.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fan_testing.live import late_brick_scenario, run_live_follower

REPO = Path(__file__).resolve().parents[1]
ROWS = [("following error mean (m)", "following_error_mean_m", "{:.3f}"),
        ("tracking error mean (m)", "tracking_error_mean_m", "{:.3f}"),
        ("tracking error p95 (m)", "tracking_error_p95_m", "{:.3f}"),
        ("target in view", "target_in_view_fraction", "{:.3f}"),
        ("follower: tracked_fraction", "tracked_fraction", "{:.2f}"),
        ("follower: frames / s (wall clock)", "fps", "{:.1f}")]


def _fan(*args: str, **kwargs: Any) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fan_sim.cli", *args], cwd=REPO,
                          capture_output=True, text=True, **kwargs)


def lockstep_run(scenario: Path, out: Path, duration: float) -> dict[str, Any]:
    done = _fan("run", str(scenario), "--vehicle", "px4", "--duration", str(duration),
                "--out", str(out), "--no-record", "--quiet", timeout=600)
    if done.returncode not in (0, 1):  # 1: an [expect] bound failed, still a result
        sys.exit(f"bench_live: fan run --vehicle px4 failed:\n{done.stderr}")
    return dict(json.loads((out / "summary.json").read_text()))


def live_run(scenario: Path, out: Path, duration: float) -> dict[str, Any]:
    sim_out, live_out = out / "sim", out / "live"
    sim = subprocess.Popen(
        [sys.executable, "-m", "fan_sim.cli", "sim", str(scenario), "--out", str(sim_out),
         "--quiet"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (sim_out / "camera.sdp").exists():
            if sim.poll() is not None or time.monotonic() > deadline:
                sys.exit(f"bench_live: fan sim did not start streaming:\n"
                         f"{sim.stderr.read() if sim.stderr else ''}")
            time.sleep(0.2)
        live = run_live_follower(scenario, "udpin:127.0.0.1:14540", sim_out / "camera.sdp",
                                 live_out, duration, timeout_s=600)
        sim.send_signal(signal.SIGINT)
        sim.communicate(timeout=60)
    finally:
        if sim.poll() is None:
            sim.kill()
    if live.returncode not in (0, 1):
        sys.exit(f"bench_live: the live follower failed:\n{live.stderr}")
    truth = json.loads((sim_out / "summary.json").read_text())
    follower = json.loads((live_out / "summary.json").read_text())
    return {**truth, "tracked_fraction": follower["tracked_fraction"],
            "fps": follower["fps"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=2, help="live runs (default 2)")
    parser.add_argument("--duration", type=float, default=20.0,
                        help="seconds of following per run (default 20)")
    args = parser.parse_args()
    if not os.environ.get("PX4_BUILD_DIR"):
        sys.exit("bench_live: set PX4_BUILD_DIR to a PX4 SITL build folder (docs/px4.md)")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        scenario = late_brick_scenario(folder)
        columns = [("fan run --vehicle px4", lockstep_run(scenario, folder / "lockstep",
                                                          args.duration))]
        for k in range(args.runs):
            columns.append((f"live #{k + 1}", live_run(scenario, folder / f"live{k}",
                                                       args.duration)))
    lockstep = columns[0][1]
    lockstep["fps"] = lockstep.get("frames", 0) / max(lockstep.get("wall_time_s", 1.0), 1e-9)
    print(f"live_click (brick's first push at 12 s), {args.duration:g} s of following")
    print("| | " + " | ".join(name for name, _ in columns) + " |")
    print("|---|" + "---|" * len(columns))
    for label, key, fmt in ROWS:
        cells = [fmt.format(c[key]) if isinstance(c.get(key), (int, float)) else "-"
                 for _, c in columns]
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
