"""`fan sim` without PX4 (`--no-px4`): a scripted simulator_mavlink client stands in for
PX4 on the simulator port (answers every HIL_SENSOR with armed, idle motors). The
command paces the world to the wall clock, streams the camera, records ground truth
and a summary, stops cleanly on a signal, and refuses bad input with exit 2.

The hardware path end to end without PX4: the live follower (`fan run --vehicle mavlink
--camera camera.sdp`, another process) flies `fan sim`'s world through a stand-in
autopilot (tests/fan_sim/standin_autopilot.py: PX4's two MAVLink links, fan_sim's
cascaded controller on the motors)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.io.stream import StreamReader, read_intrinsics, read_sdp
from fan_core.types import CameraIntrinsics
from fan_sim.cli import main
from fan_sim.physics import build_model
from fan_sim.scenario import load_scenario
from fan_sim.simulator import Pacer, read_truth, truth_metrics
from fan_sim.vehicle.params import QuadParams
from fan_testing.live import run_live_follower

from .standin_autopilot import StandInAutopilot

pytest.importorskip("av")

REPO = Path(__file__).parents[2]
INSTANCE = 41  # simulator port 4601: clear of a real PX4 SITL on 4560


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ScriptedPx4:
    """Connects to the simulator port like PX4's simulator_mavlink and answers each
    HIL_SENSOR with HIL_ACTUATOR_CONTROLS (armed, motors off: the vehicle stays put)."""

    def __init__(self, port: int, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.mav = mavlink2.MAVLink(self, srcSystem=1, srcComponent=1)
        self.sensors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def _run(self) -> None:
        self.sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not data:
                return
            for msg in self.mav.parse_buffer(data) or ():
                if msg.get_type() == "HIL_SENSOR":
                    self.sensors += 1
                    self.mav.hil_actuator_controls_send(
                        msg.time_usec, [0.0] * 16, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, 1)

    def close(self) -> None:
        self._stop.set()
        self.sock.close()
        self._thread.join(2.0)


def _fan_sim(out: Path, stream_port: int, *extra: str, scenario: str = "live_click"
             ) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "fan_sim.cli", "sim", scenario, "--no-px4",
         "--instance", str(INSTANCE), "--stream", f"udp://127.0.0.1:{stream_port}",
         "--out", str(out), "--quiet", *extra],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONWARNINGS": "ignore"})


def _wait_streaming(proc: subprocess.Popen[str], out: Path, px4: ScriptedPx4) -> None:
    deadline = time.monotonic() + 60
    while not (out / "truth.jsonl").exists() or px4.sensors < 250:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr
        time.sleep(0.05)


def _check_run(out: Path, port: int, frames: list[np.ndarray], speed: float) -> list[dict]:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["armed"] is True
    # Paced: never faster than --speed (loosely: not much slower on a loaded machine).
    assert 0.2 * speed < summary["real_time_factor"] < 1.1 * speed
    # 30 Hz camera from arming on.
    truth = read_truth(out / "truth.jsonl")
    assert len(truth) == pytest.approx(summary["sim_duration_s"] * 30, abs=3)
    assert summary["frames_streamed"] >= len(truth)
    assert all(f.shape == (240, 320, 3) for f in frames)
    # Ground truth: the vehicle sits at its start (motors off), the brick at its start
    # (it moves at 6 s); times restart at arming and rise by 1/30 s (4 ms physics grid).
    times = np.array([r["t"] for r in truth])
    assert times[0] < 0.05 and np.allclose(np.diff(times), 1 / 30, atol=0.005)
    assert np.mean(np.diff(times)) == pytest.approx(1 / 30, abs=1e-3)
    assert np.allclose(truth[-1]["vehicle"]["position"][:2], [0.0, -0.6], atol=0.01)
    assert np.allclose(truth[-1]["targets"]["brick"]["position"][:2], [0.0, 0.0], atol=0.01)
    assert truth[-1]["targets"]["brick"]["occluded"] is False
    # Never at the follow altitude: nothing scored, and no metric invented.
    assert summary["frames"] == 0 and "tracking_error_mean_m" not in summary
    assert read_sdp(out / "camera.sdp") == ("127.0.0.1", port)
    assert read_intrinsics(out / "camera.json") == CameraIntrinsics.from_fovy(60.0, 320, 240)
    assert (out / "recording.rrd").stat().st_size > 0
    return truth


@pytest.mark.parametrize("sig,code", [
    (signal.SIGTERM, 143),
    pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow)], ids=["sigterm", "sigint"])
def test_fan_sim_streams_records_and_stops_on_a_signal(tmp_path: Path, sig: int, code: int
                                                       ) -> None:
    out, port = tmp_path / "sim", _free_udp_port()
    frames: list[np.ndarray] = []
    with StreamReader(f"udp://127.0.0.1:{port}", CameraIntrinsics.from_fovy(60, 320, 240)) \
            as reader:
        proc = _fan_sim(out, port, "--speed", "2")
        px4 = ScriptedPx4(4560 + INSTANCE)
        try:
            _wait_streaming(proc, out, px4)
            while len(frames) < 40 and (frame := reader.read(timeout_s=3.0)) is not None:
                frames.append(frame.image)
            proc.send_signal(sig)
            t0 = time.monotonic()
            _, err = proc.communicate(timeout=20)
            stop_s = time.monotonic() - t0
        finally:
            px4.close()
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == code, err
    assert "Traceback" not in err and stop_s < 10.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    assert summary["stopped"] == signal.Signals(sig).name
    _check_run(out, port, frames, speed=2.0)
    assert len(frames) == 40  # decoded by another process from the stream
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # the bridge let go
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", 4560 + INSTANCE))


@pytest.mark.slow
def test_fan_sim_ends_after_duration(tmp_path: Path) -> None:
    out, port = tmp_path / "sim", _free_udp_port()
    frames: list[np.ndarray] = []
    with StreamReader(f"udp://127.0.0.1:{port}", CameraIntrinsics.from_fovy(60, 320, 240)) \
            as reader:
        proc = _fan_sim(out, port, "--duration", "2", "--speed", "2")
        px4 = ScriptedPx4(4560 + INSTANCE)
        try:
            while (frame := reader.read(timeout_s=3.0)) is not None:
                frames.append(frame.image)
            _, err = proc.communicate(timeout=60)
        finally:
            px4.close()
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True
    assert summary["sim_duration_s"] == pytest.approx(2.0, abs=0.05)
    truth = _check_run(out, port, frames, speed=2.0)
    # Decoded by another process from the stream (the newest frame: a loaded machine
    # drops some).
    assert len(frames) >= 0.5 * len(truth)


@pytest.mark.parametrize("args,message", [
    (["nope"], "nope"),
    (["--speed", "0"], "--speed"),
    (["--stream", "udp://127.0.0.1"], "udp://HOST:PORT"),
    (["--stream", "cam.sdp"], "--stream takes"),
    (["--px4-build", "/nonexistent"], "bin/px4"),
], ids=["scenario", "speed", "stream-url", "stream-sdp", "px4-build"])
def test_bad_input_exits_2_with_one_message(tmp_path: Path, args: list[str], message: str,
                                            capsys: pytest.CaptureFixture[str],
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PX4_BUILD_DIR", raising=False)
    argv = ["sim", *(args if args[0] == "nope" else ["live_click", *args]),
            "--out", str(tmp_path / "o"), "--quiet"]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own checks
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_pacer_holds_simulated_time_to_the_wall_clock(monkeypatch: pytest.MonkeyPatch
                                                      ) -> None:
    now = [0.0]

    def fake_sleep(s: float) -> None:
        now[0] += s

    monkeypatch.setattr(time, "sleep", fake_sleep)
    pacer = Pacer(speed=2.0, clock=lambda: now[0])
    pacer.wait_for(1.0, None)  # 1 s simulated at 2x: 0.5 s of wall time
    assert now[0] == pytest.approx(0.5) and pacer.late_frames == 0
    now[0] = 2.0  # the loop fell behind: simulated 1.2 s was due at 0.6 s
    pacer.wait_for(1.2, None)
    assert now[0] == 2.0 and pacer.late_frames == 1


def test_live_follower_flies_fan_sim_through_a_standin_autopilot(tmp_path: Path,
                                                                 late_brick: Path) -> None:
    """Three parties on real sockets and the wall clock: fan sim (world, lockstep,
    H.264 stream), the stand-in autopilot (this process), the live follower (a process:
    decoded stream, MAVLink adapter). About 40 s."""
    scenario = late_brick
    sim_out, live_out = tmp_path / "sim", tmp_path / "live"
    stream_port, mavlink_port = _free_udp_port(), _free_udp_port()
    model, _ = build_model(load_scenario(scenario))
    sim = _fan_sim(sim_out, stream_port, scenario=str(scenario))
    autopilot = StandInAutopilot(mavlink_port, 4560 + INSTANCE, QuadParams.from_model(model))
    try:
        deadline = time.monotonic() + 60
        while not (sim_out / "camera.sdp").exists():  # lockstep runs, the stream is up
            assert sim.poll() is None and time.monotonic() < deadline, sim.stderr
            time.sleep(0.1)
        live = run_live_follower(scenario, f"udpin:127.0.0.1:{mavlink_port}",
                                 sim_out / "camera.sdp", live_out, timeout_s=240)
        sim.send_signal(signal.SIGINT)
        _, err = sim.communicate(timeout=30)
    finally:
        autopilot.close()
        if sim.poll() is None:
            sim.kill()
    assert live.returncode == 0, live.stderr
    assert sim.returncode == 130 and "Traceback" not in err, err
    assert autopilot.error is None and autopilot.sensors > 1000
    follower = json.loads((live_out / "summary.json").read_text())
    summary = json.loads((sim_out / "summary.json").read_text())
    # The follower got the stream (a 30 Hz camera; perception takes what it can) and
    # flew its 20 s; lockstep never waited out its actuator timeout.
    assert follower["completed"] is True and follower["frames"] >= 200
    assert summary["lockstep_late_steps"] == 0 and summary["armed"] is True
    assert summary["following_time_s"] > 18.0
    # Took off to the follow altitude (3.5 m; the altitude band may climb 3 m more),
    # landed where it started and disarmed (the world's vehicle rests at 0.155 m).
    heights = [r["vehicle"]["position"][2] for r in read_truth(sim_out / "truth.jsonl")]
    assert 3.3 < max(heights) < 7.0
    assert heights[-1] == pytest.approx(heights[0], abs=0.05)
    # Followed the brick, scored on ground truth. Measured on this 2-core machine (five
    # runs, one beside a CPU hog): following error 0.075-0.100 m, tracking error
    # 0.15-0.21 m (p95 0.51-0.60 m), in view 1.000, tracked_fraction 1.00, 18.6 fps.
    assert follower["tracked_fraction"] > 0.9
    assert summary["following_error_mean_m"] < 0.3
    assert summary["tracking_error_mean_m"] < 0.5
    assert summary["target_in_view_fraction"] > 0.95


def _record(t: float, vehicle: tuple[float, float, float], target: tuple[float, float],
            occluded: bool = False, pixels: int | None = 50) -> dict:
    return {"t": t, "vehicle": {"position": list(vehicle)},
            "targets": {"brick": {"position": [*target, 0.1], "occluded": occluded,
                                  "in_view": True, "pixel_count": pixels}}}


def test_truth_metrics_score_the_following_only() -> None:
    dt = 1 / 30
    records = [_record(k * dt, (0.0, 0.0, 0.1 + 0.035 * k), (0.0, 0.0)) for k in range(100)]
    # 100 frames climbing (scored from 80 % of 3.5 m: 0.1 + 2.8 m), then 60 frames at
    # 3.6 m 1 m east of the target (the last 20 occluded), then landing.
    climb = [r for r in records if r["vehicle"]["position"][2] - 0.1 >= 2.8]
    follow = [_record(records[-1]["t"] + (k + 1) * dt, (1.0, 0.0, 3.6), (0.0, 0.0),
                      occluded=k >= 40, pixels=0 if k >= 50 else 50) for k in range(60)]
    land = [_record(follow[-1]["t"] + (k + 1) * dt, (1.0, 0.0, 3.0 - 0.1 * k), (0.0, 0.0))
            for k in range(30)]
    m = truth_metrics(records + follow + land, "brick", 3.5)
    scored_land = sum(r["vehicle"]["position"][2] - 0.1 >= 1.75 for r in land)
    n = len(climb) + 60 + scored_land
    assert m["frames"] == n
    # On the target during the climb, 1 m off during following and landing.
    assert m["tracking_error_mean_m"] == pytest.approx((60 + scored_land) / n, abs=1e-9)
    assert m["following_error_mean_m"] == pytest.approx(m["tracking_error_mean_m"], abs=0.03)
    assert m["visible_time_s"] == pytest.approx((n - 20) * dt, rel=1e-6)
    assert m["target_in_view_fraction"] == pytest.approx(1.0)  # 50..59 are occluded too
