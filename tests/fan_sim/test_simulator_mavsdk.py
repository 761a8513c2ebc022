"""A third-party client flies `fan sim`: a MAVSDK-Python mission (take-off to 5 m, a
10 m square in offboard position control, land) against PX4 SITL in `fan sim`'s world,
checked on fan sim's ground truth (truth.jsonl), not on what PX4 reports.

    PX4_BUILD_DIR=... pytest -m px4 tests/fan_sim/test_simulator_mavsdk.py

Skipped without PX4_BUILD_DIR or without mavsdk (3.x: it ships mavsdk_server; 4.x does
not). Uses instance 0 (TCP 4560, UDP 14540) and a free gRPC port for mavsdk_server.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fan_sim.simulator import read_truth

pytestmark = [
    pytest.mark.px4,
    pytest.mark.skipif(not os.environ.get("PX4_BUILD_DIR"),
                       reason="set PX4_BUILD_DIR to a PX4 SITL build folder to run"),
]
mavsdk = pytest.importorskip("mavsdk")
pytest.importorskip("av")

REPO = Path(__file__).parents[2]
ALTITUDE_M = 5.0
SIDE_M = 10.0
# The square's corners, north-east of the take-off point (PX4's local NED origin).
CORNERS_NE = [(0.0, SIDE_M), (SIDE_M, SIDE_M), (SIDE_M, 0.0), (0.0, 0.0)]


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _until(predicate_stream, timeout_s: float, what: str):  # noqa: ANN001, ANN202
    async def wait():  # noqa: ANN202
        async for value in predicate_stream():
            if value is not None:
                return value
        return None

    try:
        return await asyncio.wait_for(wait(), timeout_s)
    except TimeoutError:
        raise AssertionError(f"MAVSDK: {what} within {timeout_s:.0f} s") from None


async def _fly_mission(grpc_port: int) -> None:
    from mavsdk import System
    from mavsdk.offboard import PositionNedYaw

    drone = System(port=grpc_port)
    await drone.connect(system_address="udpin://0.0.0.0:14540")

    async def connected():  # noqa: ANN202
        async for state in drone.core.connection_state():
            yield True if state.is_connected else None

    async def healthy():  # noqa: ANN202
        async for health in drone.telemetry.health():
            yield True if health.is_global_position_ok and health.is_home_position_ok \
                and health.is_armable else None

    await _until(connected, 60, "no connection to PX4")
    await _until(healthy, 120, "PX4 not ready to arm")
    await drone.action.set_takeoff_altitude(ALTITUDE_M)
    await drone.action.arm()
    await drone.action.takeoff()

    async def at_altitude():  # noqa: ANN202
        async for pos in drone.telemetry.position():
            yield True if pos.relative_altitude_m > ALTITUDE_M - 0.3 else None

    await _until(at_altitude, 60, "take-off did not reach the altitude")
    await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -ALTITUDE_M, 0.0))
    await drone.offboard.start()
    for north, east in CORNERS_NE:
        await drone.offboard.set_position_ned(PositionNedYaw(north, east, -ALTITUDE_M, 0.0))

        async def reached(north: float = north, east: float = east):  # noqa: ANN202
            async for pv in drone.telemetry.position_velocity_ned():
                p = pv.position
                yield True if np.hypot(p.north_m - north, p.east_m - east) < 0.3 else None

        await _until(reached, 60, f"corner ({north}, {east}) not reached")
        await asyncio.sleep(1.0)  # hold the corner a moment
    await drone.offboard.stop()
    await drone.action.land()

    async def landed():  # noqa: ANN202
        async for in_air in drone.telemetry.in_air():
            yield True if not in_air else None

    await _until(landed, 60, "did not land")
    await asyncio.sleep(2.0)


def test_mavsdk_mission_flies_a_square_in_fan_sims_world(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    sim = subprocess.Popen(
        [sys.executable, "-m", "fan_sim.cli", "sim", "brick", "--out", str(out), "--speed",
         "2", "--no-record", "--quiet", "--stream", "udp://127.0.0.1:5690"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONWARNINGS": "ignore"})
    try:
        deadline = time.monotonic() + 120
        while not (out / "camera.sdp").exists():
            assert sim.poll() is None and time.monotonic() < deadline, sim.stderr
            time.sleep(0.2)
        asyncio.run(_fly_mission(_free_tcp_port()))
        sim.send_signal(signal.SIGINT)
        _, err = sim.communicate(timeout=30)
    finally:
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 130, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lockstep_late_steps"] == 0
    truth = read_truth(out / "truth.jsonl")
    xyz = np.array([r["vehicle"]["position"] for r in truth])
    start = xyz[0]
    height = xyz[:, 2] - start[2]
    # Ground truth, world ENU (east, north, up), relative to the take-off point: the
    # altitude held, every corner visited, back on the ground.
    assert abs(np.percentile(height, 75) - ALTITUDE_M) < 0.7
    assert height.max() < ALTITUDE_M + 1.0
    # PX4 flies its estimate: MAVSDK's 0.3 m "reached" plus the bridge's deliberate GPS
    # drift (0.3 m Gauss-Markov) between it and the truth.
    aloft = xyz[height > ALTITUDE_M - 1.0]
    for north, east in CORNERS_NE:
        gap = np.hypot(aloft[:, 0] - start[0] - east, aloft[:, 1] - start[1] - north).min()
        assert gap < 1.0, f"corner N{north} E{east}: closest {gap:.2f} m"
    # No point of the track strays far outside the square (PX4 overshoots a corner by
    # up to ~1.7 m at its cruise speed).
    east_m, north_m = aloft[:, 0] - start[0], aloft[:, 1] - start[1]
    assert east_m.min() > -2.5 and east_m.max() < SIDE_M + 2.5
    assert north_m.min() > -2.5 and north_m.max() < SIDE_M + 2.5
    assert height[-1] < 0.2 and truth[-1]["armed"] is False
