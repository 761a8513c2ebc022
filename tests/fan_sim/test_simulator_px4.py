"""The hardware path end to end against `fan sim` with the real PX4 SITL: three
processes (fan sim + PX4, the live follower), real UDP MAVLink, a real decoded H.264
stream, the wall clock. Needs a PX4 build:

    PX4_BUILD_DIR=/path/to/PX4-Autopilot/build/px4_sitl_default pytest -m px4 tests/fan_sim

Skipped when PX4_BUILD_DIR is not set. Uses instance 0 (TCP 4560, UDP 14540, 5600):
the follower's MAVLink target system is PX4's default, 1. About 90 s of wall time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fan_sim.simulator import read_truth, truth_metrics
from fan_testing.live import run_live_follower

pytest.importorskip("av")
pytestmark = [
    pytest.mark.px4,
    pytest.mark.skipif(not os.environ.get("PX4_BUILD_DIR"),
                       reason="set PX4_BUILD_DIR to a PX4 SITL build folder to run"),
]

REPO = Path(__file__).parents[2]


def _processes_using(path: Path) -> list[int]:
    """Live processes whose command line mentions `path` (PX4 runs with -w path)."""
    found = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if str(path) in cmdline:
            found.append(int(proc.name))
    return found


def test_live_follower_follows_the_brick_in_fan_sim(tmp_path: Path, late_brick: Path) -> None:
    sim_out, live_out = tmp_path / "sim", tmp_path / "live"
    scenario = str(late_brick)
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    sim = subprocess.Popen(
        [sys.executable, "-m", "fan_sim.cli", "sim", scenario, "--out", str(sim_out),
         "--quiet"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=env)
    try:
        deadline = time.monotonic() + 120
        while not (sim_out / "camera.sdp").exists():  # PX4 connected, the stream is up
            assert sim.poll() is None and time.monotonic() < deadline, sim.stderr
            time.sleep(0.2)
        live = run_live_follower(late_brick, "udpin:127.0.0.1:14540",
                                 sim_out / "camera.sdp", live_out)
        assert live.returncode == 0, live.stderr
        assert _processes_using(sim_out / "px4"), "PX4 should still run until fan sim stops"
        sim.send_signal(signal.SIGINT)  # Ctrl-C
        _, err = sim.communicate(timeout=30)
    finally:
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 130, err
    assert "Traceback" not in err
    time.sleep(0.5)
    assert _processes_using(sim_out / "px4") == []  # PX4 and its clients are gone

    follower = json.loads((live_out / "summary.json").read_text())
    assert follower["completed"] is True
    assert follower["tracked_fraction"] > 0.5
    summary = json.loads((sim_out / "summary.json").read_text())
    assert summary["stopped"] == "SIGINT" and summary["lockstep_late_steps"] == 0
    assert 0.8 < summary["real_time_factor"] < 1.1  # --speed 1: paced to the wall clock
    # Following, scored on ground truth over at least the 20 s of following.
    assert summary["following_time_s"] > 18.0
    # The feed gives the same figures after the run (its positions are rounded to 0.1 mm;
    # the following error's grids to 2 cm).
    again = truth_metrics(read_truth(sim_out / "truth.jsonl"), "brick", 3.5)
    assert again["frames"] == summary["frames"]
    assert again["following_error_mean_m"] == pytest.approx(
        summary["following_error_mean_m"], abs=0.005)
    assert again["tracking_error_mean_m"] == pytest.approx(
        summary["tracking_error_mean_m"], abs=0.001)
    # How well it follows, scored on ground truth. Measured (PX4 built from a 2026
    # snapshot, this 2-core machine): following error 0.10 / 0.12 m, tracking error 0.23 m,
    # target in view 0.98-0.99, 15.6 fps. Before the target's click snapped onto the brick
    # (the take-off leaves the vehicle 0.2-0.5 m off, the pixel 13 px beside a 9x9-pixel
    # brick, and the follower tracked the grass: a mask centred on the image) 0.5-1.1 m.
    assert summary["following_error_mean_m"] < 0.4
    assert summary["target_in_view_fraction"] > 0.9
