"""The offboard phase machine without sockets, threads or sleeping: a fake clock, a pure
PX4 model, and exact numbers (rates, timeouts) instead of wall-clock tolerances."""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import FlightMode, VelocityCommand
from fan_core.vehicle import px4
from fan_core.vehicle.base import VehicleError
from fan_core.vehicle.mavlink_settings import MavlinkSettings
from fan_core.vehicle.offboard import OffboardMachine, Phase
from fan_core.vehicle.telemetry import Telemetry

DT = 0.01  # the model PX4's step (s of its clock)


@dataclass
class ModelPx4:
    """PX4 as the adapter sees it (the same rules as fake_px4.FakePx4), as a function of
    the messages it gets; time advances only in `step()`."""

    t: float = 0.0
    armed: bool = False
    custom_mode: int = px4.CUSTOM_MODE_POSCTL
    position_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    last_setpoint_t: float = -1e9
    steps: int = 0
    setpoints: list[tuple[float, mavlink2.MAVLink_message]] = field(default_factory=list)

    def handle(self, msg: mavlink2.MAVLink_message) -> list[mavlink2.MAVLink_message]:
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.last_setpoint_t = self.t
            self.setpoints.append((self.t, msg))
            if self.armed and self.custom_mode == px4.CUSTOM_MODE_OFFBOARD:
                self.velocity_ned = np.array([msg.vx, msg.vy, msg.vz])
        elif kind == "COMMAND_LONG":
            result = mavlink2.MAV_RESULT_ACCEPTED
            if msg.command == mavlink2.MAV_CMD_DO_SET_MODE:
                mode = px4.custom_mode(int(msg.param2), int(msg.param3))
                if mode == px4.CUSTOM_MODE_OFFBOARD and self.t - self.last_setpoint_t > 0.5:
                    result = mavlink2.MAV_RESULT_DENIED
                else:
                    self.custom_mode = mode
            elif msg.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 == 1.0
            elif msg.command == mavlink2.MAV_CMD_NAV_LAND:
                self.custom_mode = px4.CUSTOM_MODE_AUTO_LAND
            return [mavlink2.MAVLink_command_ack_message(msg.command, result)]
        return []

    def step(self, heartbeats: bool = True) -> list[mavlink2.MAVLink_message]:
        self.t += DT
        self.steps += 1
        n = self.steps
        if (self.custom_mode == px4.CUSTOM_MODE_OFFBOARD
                and self.t - self.last_setpoint_t > px4.OFFBOARD_LOSS_TIMEOUT_S):
            self.custom_mode = px4.CUSTOM_MODE_AUTO_LOITER
        if self.custom_mode == px4.CUSTOM_MODE_AUTO_LAND and self.armed:
            self.velocity_ned = np.array([0.0, 0.0, 0.7])
        elif self.custom_mode != px4.CUSTOM_MODE_OFFBOARD:
            self.velocity_ned = np.zeros(3)
        if self.armed:
            self.position_ned = self.position_ned + self.velocity_ned * DT
        if self.position_ned[2] >= 0.0:
            self.position_ned[2] = 0.0
            if self.custom_mode == px4.CUSTOM_MODE_AUTO_LAND and self.armed and self.t > 0.5:
                self.armed = False
        ms = int(round(self.t * 1000))
        out = [mavlink2.MAVLink_attitude_message(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)]
        if n % 2 == 0:
            out.append(mavlink2.MAVLink_local_position_ned_message(
                ms, *map(float, self.position_ned), *map(float, self.velocity_ned)))
        if n % 50 == 0:
            out.append(mavlink2.MAVLink_estimator_status_message(
                int(self.t * 1e6), px4.ESTIMATOR_READY, 0, 0, 0, 0, 0, 0, 0, 0))
        if n % 100 == 0 and heartbeats:
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            out.append(mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base,
                self.custom_mode, mavlink2.MAV_STATE_ACTIVE, 3))
        return out


class Loop:
    """Machine + telemetry + model PX4 on one fake clock (`clock`): lockstep by default,
    where the adapter's clock is PX4's time."""

    def __init__(self, **settings: object) -> None:
        self.settings = MavlinkSettings(**settings)  # type: ignore[arg-type]
        self.machine = OffboardMachine(self.settings)
        self.tel = Telemetry(extrapolate_s=self.settings.extrapolate_s)
        self.px4 = ModelPx4()
        self.clock = 0.0
        self.sent: list[tuple[float, mavlink2.MAVLink_message]] = []

    def deliver(self, messages: list[mavlink2.MAVLink_message]) -> None:
        for msg in messages:
            self.tel.update(msg, self.clock)
            self.machine.receive(msg, self.clock, self.tel)

    def tick(self, px4_runs: bool = True, heartbeats: bool = True,
             clock_dt: float | None = None,
             inject: list[mavlink2.MAVLink_message] | None = None) -> None:
        """One model step, then one machine step (what the I/O thread does per read);
        `inject`: more messages from the autopilot, just before the machine's step."""
        self.clock += DT if clock_dt is None else clock_dt
        if px4_runs:
            self.deliver(self.px4.step(heartbeats))
        self.deliver(inject or [])
        for msg in self.machine.step(self.clock, self.tel):
            self.sent.append((self.px4.t, msg))
            self.deliver(self.px4.handle(msg))

    def run(self, seconds: float, **kwargs: object) -> None:
        for _ in range(round(seconds / DT)):
            self.tick(**kwargs)  # type: ignore[arg-type]

    def run_until(self, done, timeout_s: float) -> bool:  # noqa: ANN001
        for _ in range(round(timeout_s / DT)):
            if done():
                return True
            self.tick()
        return bool(done())

    def mode(self) -> FlightMode:
        return self.machine.mode(self.tel)

    def take_off(self, altitude: float = 2.0) -> None:
        self.run(0.3)  # first telemetry
        self.machine.takeoff(altitude, self.clock, self.tel)
        assert self.run_until(lambda: self.mode() is FlightMode.HOLD, 15.0), self.machine.error

    def setpoints(self, since: float = -1.0) -> list[tuple[float, mavlink2.MAVLink_message]]:
        return [(t, m) for t, m in self.px4.setpoints if t > since]

    def send_velocity(self, velocity: list[float], yaw: float | None = 0.0,
                      yaw_rate: float = 0.0) -> None:
        self.machine.command_velocity(
            VelocityCommand(self.clock, np.array(velocity, dtype=float), yaw, yaw_rate),
            self.clock, self.tel)


def test_takeoff_streams_then_offboard_then_arms_then_holds() -> None:
    loop = Loop()
    loop.take_off(2.0)
    assert -loop.px4.position_ned[2] == pytest.approx(2.0, abs=0.2)
    commands = [(t, m) for t, m in loop.sent if m.get_type() == "COMMAND_LONG"]
    set_mode = [t for t, m in commands if m.command == mavlink2.MAV_CMD_DO_SET_MODE]
    arm = [t for t, m in commands if m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]
    first_setpoint = loop.px4.setpoints[0][0]
    assert set_mode[0] - first_setpoint >= loop.settings.prestream_s - DT
    assert arm[0] >= set_mode[0]
    assert loop.px4.custom_mode == px4.CUSTOM_MODE_OFFBOARD and loop.px4.armed


@pytest.mark.parametrize("rate_hz", [20.0, 50.0, 100.0])
def test_setpoint_rate_is_the_rate_of_the_vehicle_clock(rate_hz: float) -> None:
    loop = Loop(setpoint_rate_hz=rate_hz)
    loop.take_off()
    t0 = loop.px4.t
    loop.run(4.0)
    times = np.array([t for t, _ in loop.setpoints(since=t0)])
    # The schedule keeps the exact average rate; with 10 ms ticks a setpoint is due at
    # most one tick late.
    assert len(times) == pytest.approx(4.0 * min(rate_hz, 1.0 / DT), abs=1)
    assert np.max(np.diff(times)) <= max(1.0 / rate_hz, DT) + DT + 1e-9


def test_a_frozen_vehicle_clock_sends_nothing_in_lockstep() -> None:
    loop = Loop()
    loop.take_off()
    count = len(loop.px4.setpoints)
    # The simulator waits on a slow detector: neither PX4's time nor the lockstep clock
    # moves, however many I/O rounds run.
    for _ in range(500):
        loop.tick(px4_runs=False, clock_dt=0.0)
    assert len(loop.px4.setpoints) == count
    loop.run(2.0)
    assert loop.mode() is FlightMode.HOLD and loop.px4.custom_mode == px4.CUSTOM_MODE_OFFBOARD


def test_wall_clock_extrapolation_is_capped_while_vehicle_time_stands() -> None:
    loop = Loop(extrapolate_s=0.1)
    loop.take_off()
    count = len(loop.px4.setpoints)
    # PX4's telemetry stops while the adapter's (wall) clock runs on for 1 s.
    for _ in range(100):
        loop.tick(px4_runs=False)
    # 0.1 s of extrapolation at 50 Hz: 5 setpoints, one more for the schedule's phase.
    assert 5 <= len(loop.px4.setpoints) - count <= 6


@pytest.mark.parametrize("jump_s", [2000.0, 6.0, 3.0, 1.0, 0.4])
def test_a_stamp_ahead_of_the_vehicle_clock_does_not_stop_the_stream(jump_s: float) -> None:
    """One ATTITUDE stamped ahead (garbled, or a spoofer on the peer's address) moves the
    vehicle clock forward until the next telemetry takes it back: at once beyond the reboot
    threshold (5 s), after a few messages that agree below it. The setpoint schedule
    follows it back instead of waiting for the future stamp (the adapter's fuzz test found
    the stream stopped and PX4 leaving OFFBOARD; a stamp 1-5 s ahead froze the clock
    until real time caught up)."""
    loop = Loop()
    loop.take_off()
    ahead = int(round((loop.px4.t + jump_s) * 1000))
    loop.tick(inject=[mavlink2.MAVLink_attitude_message(ahead, 0.0, 0.0, 0.0, 0, 0, 0)])
    assert loop.tel.vehicle_time == ahead / 1000
    t0 = loop.px4.t
    loop.run(0.2)
    assert loop.tel.vehicle_time == pytest.approx(loop.px4.t, abs=0.03)  # back on the streams
    loop.run(1.8)
    times = np.array([t for t, _ in loop.setpoints(since=t0)])
    assert len(times) == pytest.approx(2.0 * 50.0, abs=1)
    assert np.max(np.diff(times)) <= 0.02 + DT + 1e-9
    assert loop.mode() is FlightMode.HOLD and loop.px4.custom_mode == px4.CUSTOM_MODE_OFFBOARD


def test_stale_command_becomes_hold_after_exactly_the_timeout() -> None:
    loop = Loop(command_timeout_s=0.5)
    loop.take_off()
    loop.send_velocity([1.0, 0.0, 0.0])
    sent_at = loop.tel.vehicle_now(loop.clock)
    assert loop.mode() is FlightMode.VELOCITY
    assert loop.run_until(lambda: loop.mode() is FlightMode.HOLD, 2.0)
    held_at = loop.tel.vehicle_now(loop.clock)
    assert 0.5 < held_at - sent_at <= 0.5 + 2 * DT
    loop.run(2.0)
    assert np.hypot(*loop.px4.velocity_ned[:2]) < 0.05  # braked and holding


def test_velocity_is_sent_in_ned_with_limits() -> None:
    loop = Loop(max_speed_xy=3.0)
    loop.take_off()
    t0 = loop.px4.t
    loop.send_velocity([1.0, 2.0, 0.5], yaw=0.0)
    loop.run(0.1)
    sp = loop.setpoints(since=t0)[-1][1]
    assert (sp.vx, sp.vy, sp.vz) == pytest.approx((2.0, 1.0, -0.5))
    assert sp.type_mask == px4.TYPE_MASK_VELOCITY_YAW and sp.yaw == pytest.approx(math.pi / 2)
    loop.send_velocity([10.0, 0.0, 0.0], yaw=None, yaw_rate=9.0)
    loop.run(0.1)
    sp = loop.setpoints(since=t0)[-1][1]
    assert math.hypot(sp.vx, sp.vy) == pytest.approx(3.0)
    assert sp.type_mask == px4.TYPE_MASK_VELOCITY_YAW_RATE
    assert sp.yaw_rate == pytest.approx(-loop.settings.max_yaw_rate)


BAD = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize(("field_name", "command"), [
    *[(f"velocity[{i}]", dict(velocity=[bad if j == i else 0.5 for j in range(3)]))
      for i in range(3) for bad in BAD[:2]],
    ("yaw", dict(velocity=[0.5, 0.0, 0.0], yaw=math.nan)),
    ("yaw", dict(velocity=[0.5, 0.0, 0.0], yaw=math.inf)),
    ("yaw_rate", dict(velocity=[0.5, 0.0, 0.0], yaw=None, yaw_rate=-math.inf)),
])
def test_non_finite_commands_are_refused_and_the_last_setpoint_stays(
        field_name: str, command: dict) -> None:
    loop = Loop()
    loop.take_off()
    loop.send_velocity([0.3, 0.0, 0.0], yaw=0.0)
    loop.run(0.1)
    with pytest.raises(VehicleError, match=re.escape(field_name)):
        loop.send_velocity(command["velocity"], command.get("yaw", 0.0),
                           command.get("yaw_rate", 0.0))
    t0 = loop.px4.t
    loop.run(0.2)
    for _, sp in loop.setpoints(since=t0):
        values = (sp.vx, sp.vy, sp.vz, sp.yaw, sp.yaw_rate)
        assert all(math.isfinite(v) for v in values)
        assert sp.vy == pytest.approx(0.3)  # still the last valid command (east, NED y)
    assert loop.mode() is FlightMode.VELOCITY


def test_commands_on_the_ground_are_refused_and_land_does_nothing() -> None:
    loop = Loop()
    loop.run(0.5)
    with pytest.raises(VehicleError, match="on the ground"):
        loop.send_velocity([1.0, 0.0, 0.0])
    with pytest.raises(VehicleError, match="not armed"):
        loop.machine.hold(loop.clock, loop.tel)
    loop.machine.land(loop.clock, loop.tel)
    loop.run(1.0)
    assert loop.mode() is FlightMode.DISARMED
    assert not [m for _, m in loop.sent if m.get_type() == "COMMAND_LONG"
                and m.command == mavlink2.MAV_CMD_NAV_LAND]


@pytest.mark.parametrize("altitude", [0.0, -1.0, math.nan, math.inf, 31.0])
def test_bad_takeoff_altitudes_are_refused(altitude: float) -> None:
    loop = Loop(geofence_max_altitude=30.0)
    with pytest.raises(VehicleError, match="takeoff altitude"):
        loop.machine.takeoff(altitude, loop.clock, loop.tel)
    assert loop.machine.phase is Phase.IDLE


def test_link_loss_is_failsafe_on_the_adapter_clock() -> None:
    loop = Loop(heartbeat_timeout_s=3.0)
    loop.take_off()
    stopped = loop.clock
    # Heartbeats stop (telemetry goes on): FAILSAFE once heartbeat_timeout_s passed since
    # the last one (PX4 sends one a second).
    while loop.mode() is not FlightMode.FAILSAFE:
        loop.tick(heartbeats=False)
        assert loop.clock - stopped < 5.0
    assert 2.0 < loop.clock - stopped <= 3.0 + DT + 1e-9
    assert loop.machine.link_lost and "link lost" in (loop.machine.error or "")
    count = len(loop.px4.setpoints)
    loop.run(1.5, heartbeats=False)
    assert len(loop.px4.setpoints) == count  # stopped commanding
    assert loop.px4.custom_mode == px4.CUSTOM_MODE_AUTO_LOITER  # PX4's offboard loss
    loop.run(1.5)  # heartbeats are back: still FAILSAFE, latched
    assert not loop.machine.link_lost and loop.mode() is FlightMode.FAILSAFE
    loop.machine.hold(loop.clock, loop.tel)
    assert loop.run_until(lambda: loop.mode() is FlightMode.HOLD, 10.0), loop.machine.error
    assert loop.px4.custom_mode == px4.CUSTOM_MODE_OFFBOARD


def test_pilot_takeover_is_failsafe_and_latched() -> None:
    loop = Loop()
    loop.take_off()
    loop.px4.custom_mode = px4.CUSTOM_MODE_POSCTL  # the RC switch
    assert loop.run_until(lambda: loop.mode() is FlightMode.FAILSAFE, 2.0)
    assert "left OFFBOARD" in (loop.machine.error or "")
    count = len(loop.px4.setpoints)
    loop.send_velocity([1.0, 0.0, 0.0])  # ignored in FAILSAFE
    loop.run(1.0)
    assert len(loop.px4.setpoints) == count and loop.mode() is FlightMode.FAILSAFE


def test_land_ends_landed() -> None:
    loop = Loop()
    loop.take_off(1.5)
    loop.machine.land(loop.clock, loop.tel)
    assert loop.mode() is FlightMode.LANDING
    assert loop.run_until(lambda: loop.mode() is FlightMode.LANDED, 10.0)
    assert not loop.px4.armed and loop.px4.position_ned[2] == 0.0


# ---------------------------------------------------------------- property tests

finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30]))


@st.composite
def telemetry_messages(draw: st.DrawFn) -> mavlink2.MAVLink_message:
    ms = draw(st.integers(0, 2**32 - 1))
    f = [draw(finite_or_not) for _ in range(6)]
    kind = draw(st.sampled_from(["pos", "att", "home", "hb", "ack", "est", "text"]))
    if kind == "pos":
        return mavlink2.MAVLink_local_position_ned_message(ms, *f)
    if kind == "att":
        return mavlink2.MAVLink_attitude_message(ms, *f)
    if kind == "home":
        return mavlink2.MAVLink_home_position_message(0, 0, 0, f[0], f[1], f[2],
                                                      [1.0, 0.0, 0.0, 0.0], 0, 0, 0)
    if kind == "hb":
        return mavlink2.MAVLink_heartbeat_message(
            2, mavlink2.MAV_AUTOPILOT_PX4, draw(st.integers(0, 255)),
            draw(st.integers(0, 2**32 - 1)), 4, 3)
    if kind == "ack":
        return mavlink2.MAVLink_command_ack_message(draw(st.integers(0, 65535)),
                                                    draw(st.integers(0, 255)))
    if kind == "est":
        return mavlink2.MAVLink_estimator_status_message(0, draw(st.integers(0, 65535)),
                                                         *f[:6], 0.0, 0.0)
    return mavlink2.MAVLink_statustext_message(draw(st.integers(0, 7)), b"\xff\xfe junk")


@pytest.fixture(scope="module")
def flying() -> Loop:
    loop = Loop()
    loop.take_off()
    loop.sent.clear()
    loop.px4.setpoints.clear()
    return loop


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages=st.lists(telemetry_messages(), max_size=40),
       command=st.lists(finite_or_not, max_size=6))
def test_any_telemetry_never_raises_and_every_setpoint_is_finite(
        flying: Loop, messages: list[mavlink2.MAVLink_message], command: list[float]) -> None:
    loop = copy.deepcopy(flying)
    velocity = (command + [0.0, 0.0, 0.0])[:3]
    try:
        loop.send_velocity(velocity, yaw=0.0)
    except VehicleError:
        assert not all(math.isfinite(v) for v in velocity)
    for msg in messages:
        loop.tick(inject=[msg])
        loop.tick(inject=[msg])  # the setpoint is due every other tick: catch both
    loop.run(0.5)
    for _, sp in loop.px4.setpoints:
        assert all(math.isfinite(v) for v in (sp.vx, sp.vy, sp.vz, sp.yaw, sp.yaw_rate))
        assert math.hypot(sp.vx, sp.vy) <= loop.settings.max_speed_xy + 1e-6
        assert -loop.settings.max_speed_up - 1e-6 <= sp.vz <= loop.settings.max_speed_down + 1e-6
    state_position = loop.machine.position_enu(loop.tel)
    assert np.all(np.isfinite(state_position))
