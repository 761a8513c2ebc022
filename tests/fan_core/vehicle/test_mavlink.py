"""MavlinkVehicle against a scripted PX4 (fake_px4.FakePx4) over loopback UDP: the wire
protocol, frames, signing and links. The flight logic's timing is tested without sockets
in test_offboard.py; the behaviour every adapter shares in tests/test_vehicle_contract.py."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import FlightMode, VelocityCommand
from fan_core.vehicle.mavlink import MavlinkSettings, MavlinkVehicle, load_signing_key
from fan_core.vehicle.px4 import (
    CUSTOM_MODE_OFFBOARD,
    TYPE_MASK_VELOCITY_YAW,
    TYPE_MASK_VELOCITY_YAW_RATE,
)
from tests.fan_core.vehicle.fake_px4 import take_off, wait_for

KEY_HEX = "7f" * 16 + "3a" * 16


def test_takeoff_streams_first_then_offboard_then_arms(fly) -> None:
    vehicle, peer = fly()
    take_off(vehicle, 2.0)
    state = vehicle.state()
    assert state.position[2] == pytest.approx(2.0, abs=0.25)
    assert peer.state.custom_mode == CUSTOM_MODE_OFFBOARD == 393216
    first_setpoint = peer.setpoints()[0].t
    set_mode = peer.commands(mavlink2.MAV_CMD_DO_SET_MODE)
    arm = peer.commands(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert set_mode and arm
    assert set_mode[0].t - first_setpoint > 1.0  # > 1 s of setpoints before OFFBOARD
    assert (set_mode[0].msg.param1, set_mode[0].msg.param2) == (1.0, 6.0)
    assert arm[0].msg.param1 == 1.0 and arm[0].t >= set_mode[0].t
    sp = peer.setpoints()[-1].msg
    assert sp.type_mask == TYPE_MASK_VELOCITY_YAW == 0x09C7
    assert sp.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
    assert (sp.target_system, sp.target_component) == (1, 1)


def test_velocity_commands_are_converted_enu_to_ned(fly) -> None:
    vehicle, peer = fly()
    take_off(vehicle)
    t0 = peer.sim_time()
    vehicle.send_velocity(VelocityCommand(0.0, np.array([1.0, 2.0, 0.5]), yaw=0.0))
    assert wait_for(lambda: len(peer.setpoints(since=t0 + 0.05)) > 0)
    sp = peer.setpoints(since=t0 + 0.05)[0].msg
    assert sp.type_mask == TYPE_MASK_VELOCITY_YAW
    assert (sp.vx, sp.vy, sp.vz) == pytest.approx((2.0, 1.0, -0.5))  # north, east, down
    assert sp.yaw == pytest.approx(np.pi / 2)  # ENU east = NED 90 deg
    assert vehicle.state().mode is FlightMode.VELOCITY

    t1 = peer.sim_time()
    vehicle.send_velocity(VelocityCommand(0.0, np.array([0.0, 0.0, 0.0]), yaw=None, yaw_rate=0.3))
    assert wait_for(lambda: len(peer.setpoints(since=t1 + 0.05)) > 0)
    sp = peer.setpoints(since=t1 + 0.05)[0].msg
    assert sp.type_mask == TYPE_MASK_VELOCITY_YAW_RATE == 0x05C7
    assert sp.yaw_rate == pytest.approx(-0.3)  # CCW up (ENU) = CCW seen from above = -NED


def test_telemetry_is_enu_flu_in_the_vehicle_clock(fly) -> None:
    vehicle, peer = fly()
    with peer._lock:
        peer.state.position_ned = np.array([1.0, 2.0, -3.0])
        peer.state.velocity_ned = np.array([0.5, -0.25, 0.1])
        peer.state.yaw_ned = 0.0  # facing north
    assert wait_for(lambda: vehicle.state().position[2] > 2.9)
    state = vehicle.state()
    assert state.position == pytest.approx([2.0, 1.0, 3.0])
    assert state.yaw == pytest.approx(np.pi / 2, abs=1e-6)  # north is ENU yaw +90 deg
    assert abs(state.timestamp - peer.sim_time()) < 0.1


def test_telemetry_samples_between_reads_are_kept(fly) -> None:
    """`states_since` gives every attitude / position sample since a time, in order, so
    the follower interpolates the pose at a frame's capture between samples a telemetry
    period apart (the fake sends ATTITUDE at 100 Hz), not between its own reads."""
    vehicle, peer = fly()
    with peer._lock:  # flying offboard east at 1 m/s (its setpoint stream never ends)
        peer.state.armed, peer.state.custom_mode = True, CUSTOM_MODE_OFFBOARD
        peer.state.last_setpoint_t = 1e9
        peer.state.velocity_ned = np.array([0.0, 1.0, 0.0])
        peer.state.position_ned = np.array([0.0, 0.0, -2.0])
    assert wait_for(lambda: vehicle.state().timestamp > 1.0)
    t = vehicle.state().timestamp
    assert wait_for(lambda: vehicle.state().timestamp > t + 0.5)
    samples = vehicle.states_since(t)
    times = np.array([s.timestamp for s in samples])
    assert times[0] > t and np.all(np.diff(times) > 0)
    assert len(samples) >= 40  # >= 0.5 s at 100 Hz, less what the fake's pacing loses
    assert np.median(np.diff(times)) == pytest.approx(0.01, abs=0.002)
    # Each sample is the state of its time: the east position grows at about 1 m/s (the
    # adapter extrapolates positions to the attitude's time, which a loaded machine's
    # pacing of the fake makes uneven).
    east = np.array([s.position[0] for s in samples])
    assert np.all(np.diff(east) >= -0.02)
    assert np.polyfit(times, east, 1)[0] == pytest.approx(1.0, abs=0.3)
    assert all(s.timestamp > times[-1] for s in vehicle.states_since(times[-1]))


def test_speed_limit_and_geofence(fly) -> None:
    vehicle, peer = fly(geofence_radius=1.0, max_speed_xy=3.0)
    take_off(vehicle)
    t = peer.sim_time()
    vehicle.send_velocity(VelocityCommand(0.0, np.array([10.0, 0.0, 0.0]), yaw=0.0))
    assert wait_for(lambda: len(peer.setpoints(since=t + 0.03)) > 0)
    sp = peer.setpoints(since=t + 0.03)[0].msg
    assert np.hypot(sp.vx, sp.vy) == pytest.approx(3.0, abs=1e-3)
    with peer._lock:
        peer.state.position_ned = peer.state.position_ned + np.array([0.0, 3.0, 0.0])  # 3 m east
    t = peer.sim_time()
    vehicle.send_velocity(VelocityCommand(0.0, np.array([1.0, 0.0, 0.0]), yaw=0.0))
    assert wait_for(lambda: len(peer.setpoints(since=t + 0.05)) > 0)
    sp = peer.setpoints(since=t + 0.05)[0].msg
    assert sp.vy < -0.5  # east is out of the fence: pushed back west


def test_link_loss_is_failsafe_and_stops_commanding(fly) -> None:
    vehicle, peer = fly()
    take_off(vehicle)
    peer.heartbeats = False
    lost_at = peer.sim_time()
    assert wait_for(lambda: vehicle.state().mode is FlightMode.FAILSAFE, 5.0)
    assert vehicle.link_lost and "link lost" in (vehicle.error or "")
    assert peer.sim_time() - lost_at >= 2.0  # heartbeat_timeout_s = 3 s minus one period
    detected = peer.sim_time()
    assert wait_for(lambda: peer.sim_time() > detected + 1.5)
    assert len(peer.setpoints(since=detected + 0.1)) == 0
    assert peer.state.custom_mode != CUSTOM_MODE_OFFBOARD  # the fake's offboard loss: Hold

    # The peer is forgotten on link loss and chosen again by its next HEARTBEAT.
    assert vehicle.peer_address is None
    peer.heartbeats = True
    assert wait_for(lambda: not vehicle.link_lost, 5.0)
    assert vehicle.peer_address == peer.address
    assert vehicle.state().mode is FlightMode.FAILSAFE  # latched until asked
    vehicle.hold()
    assert wait_for(lambda: vehicle.state().mode is FlightMode.HOLD), vehicle.error
    assert peer.state.custom_mode == CUSTOM_MODE_OFFBOARD


def test_no_takeoff_without_a_valid_local_position(fly) -> None:
    vehicle, peer = fly()
    peer.estimator_flags = 0  # EKF not ready: never a valid local position
    vehicle.takeoff(2.0)
    time.sleep(0.5)
    assert vehicle.state().mode is FlightMode.TAKEOFF
    assert not peer.commands(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM)
    assert not peer.setpoints()


def test_signing_with_a_shared_key(fly, monkeypatch) -> None:
    monkeypatch.setenv("FAN_TEST_KEY", KEY_HEX)
    vehicle, peer = fly(peer_key=bytes.fromhex(KEY_HEX), signing_key_env="FAN_TEST_KEY")
    take_off(vehicle, 1.0)
    assert peer.mav.signing.goodsig_count > 50
    assert peer.mav.signing.badsig_count == 0


def test_signing_rejects_an_unsigned_vehicle(fly, monkeypatch) -> None:
    monkeypatch.setenv("FAN_TEST_KEY", KEY_HEX)
    vehicle, peer = fly(signing_key_env="FAN_TEST_KEY")
    assert wait_for(lambda: peer.sim_time() > 3.0)
    assert not vehicle.connected and vehicle.state().timestamp == 0.0


def test_signing_key_sources_and_errors(tmp_path, monkeypatch) -> None:
    hex_file = tmp_path / "key.hex"
    hex_file.write_text(KEY_HEX + "\n")
    raw_file = tmp_path / "key.bin"
    raw_file.write_bytes(bytes.fromhex(KEY_HEX))
    assert load_signing_key(MavlinkSettings(signing_key_file=hex_file)) == bytes.fromhex(KEY_HEX)
    assert load_signing_key(MavlinkSettings(signing_key_file=raw_file)) == bytes.fromhex(KEY_HEX)
    assert load_signing_key(MavlinkSettings()) is None
    monkeypatch.setenv("FAN_TEST_KEY", "not-a-key-secret-words")
    with pytest.raises(ValueError, match="64 hex characters") as err:
        load_signing_key(MavlinkSettings(signing_key_env="FAN_TEST_KEY"))
    assert "secret" not in str(err.value)
    monkeypatch.delenv("FAN_TEST_KEY")
    with pytest.raises(ValueError, match="is not set"):
        load_signing_key(MavlinkSettings(signing_key_env="FAN_TEST_KEY"))


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    yield master, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_serial_link_heartbeats_both_ways(pty_pair) -> None:
    master, device = pty_pair
    vehicle = MavlinkVehicle(MavlinkSettings(connection=f"serial:{device}:57600"))

    class Port:
        def write(self, data: bytes) -> None:
            os.write(master, data)

    px4 = mavlink2.MAVLink(Port(), srcSystem=1, srcComponent=1)
    px4.robust_parsing = True
    heard: list[mavlink2.MAVLink_message] = []
    try:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (vehicle.connected and heard):
            px4.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 3)
            time.sleep(0.2)
            os.set_blocking(master, False)
            try:
                heard += [m for m in px4.parse_buffer(os.read(master, 4096)) or ()
                          if m.get_type() == "HEARTBEAT"]
            except BlockingIOError:
                pass
        assert vehicle.connected
        assert heard and heard[0].type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert (heard[0].get_srcSystem(), heard[0].get_srcComponent()) == (1, 191)
    finally:
        vehicle.close()


def test_wait_for_vehicle_time_follows_the_autopilot_clock(fly) -> None:
    vehicle, peer = fly()
    assert vehicle.wait_for_vehicle_time(0.5, timeout_s=5.0)
    assert vehicle.state().timestamp >= 0.5
    peer.paused = True
    time.sleep(0.05)
    started = time.monotonic()
    assert not vehicle.wait_for_vehicle_time(peer.sim_time() + 1.0, timeout_s=0.2)
    assert 0.15 < time.monotonic() - started < 1.0
