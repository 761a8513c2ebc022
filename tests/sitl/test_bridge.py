"""The PX4 bridge against a scripted simulator_mavlink client: messages, units, frames,
lockstep, and the motor mapping of PX4's none_iris onto the MuJoCo quadrotor."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sitl.bridge import HIL_SENSOR_FIELDS, BridgeError, BridgeSettings, Px4Bridge
from sitl.sensors import GeoReference, NoiseModel, SensorModel, pressure_pa


def wait_count(client, kind: str, n: int, timeout_s: float = 5.0) -> list:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and len(client.of_type(kind)) < n:
        time.sleep(0.01)
    return client.of_type(kind)


def test_hil_sensor_at_rest_in_px4_units_and_frames(world, link) -> None:
    bridge, client = link()
    for _ in range(250):  # one simulated second at 250 Hz
        bridge.step()
    sensors = wait_count(client, "HIL_SENSOR", 250)
    assert len(sensors) == 250  # one per physics step at 250 Hz physics
    times = np.array([m.time_usec for m in sensors])
    assert times[0] > 0 and np.all(np.diff(times) == 4000)  # sim time, 4 ms steps
    last = sensors[-1]
    assert last.fields_updated == HIL_SENSOR_FIELDS == 0x1BFF
    assert last.id == 0
    # Specific force in FRD: the ground pushes up, so z reads -g.
    assert (last.xacc, last.yacc) == pytest.approx((0.0, 0.0), abs=1e-3)
    assert last.zacc == pytest.approx(-9.81, abs=0.05)
    assert (last.xgyro, last.ygyro, last.zgyro) == pytest.approx((0, 0, 0), abs=1e-6)
    # The scenario's vehicle faces north (ENU yaw 90 deg): FRD is aligned with NED, so
    # the body field is the Earth field in NED (gauss).
    field = GeoReference().field_ned()
    assert (last.xmag, last.ymag, last.zmag) == pytest.approx(tuple(field), abs=1e-4)
    z = world.vehicle_pose().position[2]
    assert last.abs_pressure == pytest.approx(pressure_pa(488.0 + z) / 100.0, abs=1e-3)  # hPa
    assert last.pressure_alt == pytest.approx(488.0 + z, abs=0.01)


def test_hil_gps_and_state_quaternion(world, link) -> None:
    bridge, client = link()
    for _ in range(250):
        bridge.step()
    gps = wait_count(client, "HIL_GPS", 10)
    assert len(gps) == 10  # 10 Hz
    g = gps[-1]
    geo = GeoReference()
    east, north, up = world.vehicle_pose().position
    assert g.fix_type >= 3
    assert g.lat == pytest.approx((geo.latitude_deg + math.degrees(north / 6378137.0)) * 1e7,
                                  abs=2)
    lon = geo.longitude_deg + math.degrees(
        east / (6378137.0 * math.cos(math.radians(geo.latitude_deg))))
    assert g.lon == pytest.approx(lon * 1e7, abs=2)
    assert g.alt == pytest.approx((geo.altitude_m + up) * 1000, abs=2)  # mm
    assert (g.vn, g.ve, g.vd) == (0, 0, 0)
    state = wait_count(client, "HIL_STATE_QUATERNION", 50)
    assert len(state) == 50
    # Facing north, level: FRD in NED is the identity rotation.
    assert np.abs(state[-1].attitude_quaternion) == pytest.approx([1, 0, 0, 0], abs=1e-6)


def test_noise_is_realistic_and_seeded(world, link) -> None:
    bridge, client = link(noise=NoiseModel(), seed=3)
    for _ in range(500):
        bridge.step()
    sensors = wait_count(client, "HIL_SENSOR", 500)[250:]  # settled on the ground
    accel_z = np.array([m.zacc for m in sensors])
    gyro_x = np.array([m.xgyro for m in sensors])
    assert 0.015 < accel_z.std() < 0.06 and abs(accel_z.mean() + 9.81) < 0.05
    assert 0.001 < gyro_x.std() < 0.006

    def first_accel(seed: int) -> np.ndarray:
        model = SensorModel(GeoReference(), NoiseModel(), seed)
        level = np.array([1.0, 0.0, 0.0, 0.0])
        return model.imu(np.zeros(3), np.zeros(3), level, np.zeros(3), 0.004).accel_frd

    assert np.array_equal(first_accel(3), first_accel(3))  # a seed gives the same run
    assert not np.array_equal(first_accel(3), first_accel(4))


def test_lockstep_waits_for_px4_after_its_first_controls(world, link) -> None:
    bridge, client = link(actuator_timeout_s=0.3)
    started = time.monotonic()
    for _ in range(20):
        bridge.step()  # before PX4's first controls: free running, no waiting
    assert time.monotonic() - started < 0.3 and not bridge.lockstep

    assert len(wait_count(client, "HIL_SENSOR", 20)) == 20
    client.answer = np.array([0.1, 0.2, 0.3, 0.4])
    client.answer_delay_s = 0.05  # PX4 takes 50 ms (wall) to answer each HIL_SENSOR
    bridge.step()
    time.sleep(0.15)
    bridge.step()  # reads the first answer: lockstep from now on
    assert bridge.lockstep
    started = time.monotonic()
    for _ in range(5):
        bridge.step()
    elapsed = time.monotonic() - started
    assert elapsed >= 5 * 0.05  # each step waited for its answer
    assert bridge.late_steps == 0
    bridge.step()
    assert world.motor_commands() == pytest.approx([0.1, 0.2, 0.3, 0.4])

    client.answer = None  # PX4 stops answering: each step waits at most the timeout
    started = time.monotonic()
    bridge.step()
    assert 0.25 <= time.monotonic() - started < 1.0 and bridge.late_steps == 1


def test_stale_controls_do_not_release_a_step(world, link) -> None:
    bridge, client = link(actuator_timeout_s=0.3)
    bridge.step()
    client.send_controls(np.zeros(4), 1)  # enters lockstep, answers nothing recent
    time.sleep(0.05)
    bridge.step()
    assert bridge.lockstep
    client.send_controls(np.full(4, 0.5), 1)  # stamped long before the next sensors
    started = time.monotonic()
    bridge.step()
    assert time.monotonic() - started >= 0.25 and bridge.late_steps >= 1


def test_px4_motor_numbering_matches_the_model(world, link) -> None:
    """Raise pairs of PX4 motors and check the body turns the way none_iris says."""
    bridge, client = link(actuator_timeout_s=1.0)

    def rates_with(controls: list[float]) -> np.ndarray:
        world.reset()
        bridge.controls = np.array(controls)
        sent = bridge.sensor_messages
        for _ in range(25):
            bridge.step()
        last = wait_count(client, "HIL_SENSOR", sent + 25)[sent + 24]
        return np.array([last.xgyro, last.ygyro, last.zgyro])

    base = 0.55
    hi = 0.65
    # M1 front-right, M2 rear-left, M3 front-left, M4 rear-right (FRD).
    pitch = rates_with([hi, base, hi, base])  # front up: nose up = +pitch rate (FRD y)
    assert pitch[1] > 0.2 and abs(pitch[0]) < 0.05
    roll = rates_with([hi, base, base, hi])  # right side up: roll left = -roll rate (FRD x)
    assert roll[0] < -0.2 and abs(roll[1]) < 0.1
    # The diagonal pairs differ in spin: their drag torque yaws the body. (Their arms
    # differ too, 0.245 vs 0.1875 m, so a little roll comes with it.)
    ccw = rates_with([hi, hi, base, base])  # M1, M2 spin CCW: the body turns CW = +FRD z
    cw = rates_with([base, base, hi, hi])  # M3, M4 spin CW: the body turns CCW = -FRD z
    assert ccw[2] > 0.05 and cw[2] < -0.05 and abs(ccw[1]) < 0.05 and abs(cw[1]) < 0.05


def test_closed_connection_is_an_error(world, link) -> None:
    bridge, client = link(actuator_timeout_s=1.0)
    bridge.step()
    client.send_controls(np.zeros(4), 10**12)
    time.sleep(0.05)
    bridge.step()
    client.close()
    with pytest.raises(BridgeError, match="closed the simulator connection"):
        for _ in range(10):
            bridge.step()


def test_the_world_must_have_external_motors(scenario) -> None:
    from fan_sim.world import World

    world = World(scenario, segmentation=False)
    with pytest.raises(BridgeError, match="external_motors=True"):
        Px4Bridge(world, BridgeSettings(instance=37))
