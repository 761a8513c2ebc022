"""SIGTERM (a CI timeout) and Ctrl-C, even twice, end `fan run` like one Ctrl-C: the run
stops at a frame, summary.json is written (completed false) and the recording is valid."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rerun.chunk as rrc

REPO = Path(__file__).parents[2]


def _rerun_verify(path: Path) -> str:
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
                         capture_output=True, text=True, timeout=60)
    return out.stdout + out.stderr


@pytest.mark.parametrize("signals,code", [
    ((signal.SIGTERM, signal.SIGINT, signal.SIGTERM), 143),
    ((signal.SIGINT, signal.SIGINT), 130),
], ids=["sigterm-then-more", "sigint-twice"])
def test_a_signal_ends_the_run_with_its_summary_and_recording(
        tmp_path: Path, signals: tuple[int, ...], code: int) -> None:
    out = tmp_path / "out"
    # -m from the repository root: this checkout's code, as the tests import it.
    proc = subprocess.Popen(
        [sys.executable, "-m", "fan_sim.cli", "run", "rc_car", "--duration", "60",
         "--out", str(out), "--quiet"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONWARNINGS": "ignore"})
    try:
        deadline = time.monotonic() + 60.0
        rrd = out / "recording.rrd"
        # Following: camera frames reach the file (the scene alone is a few kB).
        while not rrd.exists() or rrd.stat().st_size < 100_000:
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.05)
        for s in signals:
            proc.send_signal(s)
            time.sleep(0.3)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    assert "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    assert summary["stopped"] == signal.Signals(signals[0]).name
    assert summary["sim_duration_s"] < 60.0
    assert "verified without error" in _rerun_verify(out / "recording.rrd")
    # The last chunk of per-frame columns is written at the stop: a pose per frame
    # followed (30 Hz), to the end.
    reader = rrc.RrdReader(str(out / "recording.rrd"))
    poses = sum(len(c.to_record_batch()) for c in reader.stream(
        store=reader.recordings()[0]).to_chunks()
        if c.entity_path == "/world/follower" and "Transform3D:translation"
        in c.to_record_batch().schema.names)
    assert poses == pytest.approx(30 * summary["follow_duration_s"], abs=2), summary
    assert poses > 10
