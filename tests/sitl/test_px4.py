"""Closed loop with the real PX4 SITL in lockstep. Needs a PX4 build:

    PX4_BUILD_DIR=/path/to/PX4-Autopilot/build/px4_sitl_default pytest -m px4 tests/sitl

Skipped when PX4_BUILD_DIR is not set. Uses TCP 4560 and UDP 14540/14580 (instance 0).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from fan_core.types import FlightMode, VelocityCommand
from fan_core.vehicle import px4
from fan_sim.world import World
from sitl.session import Px4Session

pytestmark = [
    pytest.mark.px4,
    pytest.mark.skipif(not os.environ.get("PX4_BUILD_DIR"),
                       reason="set PX4_BUILD_DIR to a PX4 SITL build folder to run"),
]


def run_until(session: Px4Session, done, timeout_s: float) -> bool:  # noqa: ANN001
    """Step in lockstep until `done()` or `timeout_s` of simulated time."""
    end = session.port.time + timeout_s
    while session.port.time < end:
        for _ in range(10):
            session.step()
        if done():
            return True
    return False


def test_px4_takes_off_hovers_flies_a_velocity_and_lands(scenario, tmp_path: Path) -> None:
    world = World(scenario, external_motors=True, segmentation=False)
    with Px4Session(world, tmp_path / "px4") as session:
        vehicle = session.vehicle
        start = world.vehicle_pose().position
        vehicle.takeoff(4.0)
        assert run_until(session, lambda: vehicle.state().mode is FlightMode.HOLD, 20.0), \
            vehicle.error
        assert world.time < 8.0  # airborne about as fast as the in-process vehicle
        run_until(session, lambda: False, 3.0)
        here = world.vehicle_pose().position
        assert here[2] - start[2] == pytest.approx(4.0, abs=0.4)
        assert np.linalg.norm(here[:2] - start[:2]) < 1.0

        # 1 m/s east for 5 s, heading north, commands at 30 Hz like the follower's.
        t0, p0 = world.time, world.vehicle_pose().position
        while world.time < t0 + 5.0:
            vehicle.send_velocity(VelocityCommand(world.time, np.array([1.0, 0.0, 0.0]),
                                                  yaw=np.pi / 2))
            run_until(session, lambda: False, 1.0 / 30.0)
        moved = world.vehicle_pose().position - p0
        assert moved[0] == pytest.approx(4.5, abs=1.0)  # 5 m less the acceleration
        assert abs(moved[1]) < 0.7 and abs(moved[2]) < 0.5
        assert world.vehicle_velocity()[0] == pytest.approx(1.0, abs=0.3)
        assert abs(vehicle.state().yaw - np.pi / 2) < 0.1

        # No command for a while: the adapter hovers, PX4 stays in OFFBOARD.
        assert run_until(session, lambda: vehicle.state().mode is FlightMode.HOLD, 2.0)
        run_until(session, lambda: False, 2.0)
        assert np.linalg.norm(world.vehicle_velocity()) < 0.3

        # The adapter stops commanding, as on link loss: after COM_OF_LOSS_T PX4 holds
        # (COM_OBL_RC_ACT = 5, AUTO.LOITER); hold() takes it back into OFFBOARD.
        vehicle.fail("test: stop commanding as on link loss")
        lost_at = world.time
        assert run_until(session, lambda: vehicle.autopilot_mode == px4.CUSTOM_MODE_AUTO_LOITER,
                         5.0)
        assert world.time - lost_at >= 1.0  # COM_OF_LOSS_T of simulated time
        assert vehicle.state().mode is FlightMode.FAILSAFE
        run_until(session, lambda: False, 2.0)
        assert np.linalg.norm(world.vehicle_velocity()) < 0.3
        vehicle.hold()
        assert run_until(session, lambda: vehicle.state().mode is FlightMode.HOLD, 10.0), \
            vehicle.error
        assert px4.main_mode(vehicle.autopilot_mode) == px4.MAIN_MODE_OFFBOARD

        vehicle.land()
        assert run_until(session, lambda: vehicle.state().mode is FlightMode.LANDED, 30.0), \
            vehicle.error
        assert world.vehicle_pose().position[2] == pytest.approx(start[2], abs=0.1)
        assert session.bridge is not None and session.bridge.late_steps == 0
    assert not session.process.running


def test_px4_follows_the_car_through_a_tunnel_pass(scenario, tmp_path: Path) -> None:
    from fan_sim.runner import RunOptions, run_scenario

    # 30 s of following covers the first tunnel pass (the car is inside at 25.4-26.9 s).
    result = run_scenario(scenario, tmp_path, RunOptions(
        vehicle="px4", duration_s=30.0, record=False, progress=False))
    summary = result.summary
    assert result.completed and summary["vehicle"] == "px4", summary
    assert summary["tracking_error_mean_m"] < 1.5, summary
    assert summary["target_in_view_fraction"] > 0.8
    tunnel = summary["occlusions"][0]
    assert 24.0 < tunnel["start_s"] < 27.0
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] < 3.0
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "px4" / "px4.log").is_file()


def test_px4_follows_the_car_under_the_realistic_profile(scenario, tmp_path: Path) -> None:
    """`paper_dino` under PX4: DINO-SOLO's 64 ms a frame (the frames meanwhile dropped),
    a lossy camera, 3 m/s of wind with gusts on the airframe PX4 flies, and the camera
    cast from PX4's EKF2 estimate instead of the simulator's truth."""
    from fan_sim.runner import RunOptions, run_scenario

    result = run_scenario(scenario, tmp_path, RunOptions(
        vehicle="px4", realism="paper_dino", duration_s=30.0, record=False, progress=False))
    summary = result.summary
    realism = summary["realism"]
    assert result.completed and summary["vehicle"] == "px4", summary
    assert realism["pose"] == "estimated (EKF2)"
    assert realism["latency_mean_s"] == pytest.approx(1 / 15.67, rel=0.05)
    assert realism["frames_replaced"] > 0.5 * realism["frames_processed"]
    assert realism["commands_delivered"] >= realism["frames_processed"] - 2
    # measured (20 s): tracking error 0.41 m (0.27 m ideal under PX4), in view 1.000
    assert summary["tracking_error_mean_m"] < 1.0, summary
    assert summary["target_in_view_fraction"] > 0.9
    tunnel = summary["occlusions"][0]
    assert tunnel["reacquired_after_s"] is not None and tunnel["reacquired_after_s"] < 3.0
