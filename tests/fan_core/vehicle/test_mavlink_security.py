"""The adapter under attack (issue 9, items 1-4): each defect found by probing it, reproduced
with scripted pymavlink peers on 127.0.0.1, bounded in time.

- Other senders cannot take the link: the peer is the first valid autopilot HEARTBEAT (or
  the udpout address); everything else is dropped without changing any state.
- A flood of junk keeps the setpoint stream to the peer at its rate and PX4 in OFFBOARD.
- A forged signature with a future timestamp does not kill a signed link.
- Non-finite commands are refused, naming the field; the last valid setpoint stays.
- A second adapter on a bound udpin port fails with "address in use".
"""

from __future__ import annotations

import math
import pickle
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import FlightMode, VelocityCommand
from fan_core.vehicle.base import VehicleError
from fan_core.vehicle.mavlink import MavlinkSettings, MavlinkVehicle
from fan_core.vehicle.mavlink_codec import MavlinkCodec, signing_timestamp
from fan_core.vehicle.px4 import CUSTOM_MODE_OFFBOARD, CUSTOM_MODE_POSCTL
from tests.fan_core.vehicle.fake_px4 import FakePx4, lockstep_clock, take_off, wait_for

KEY = bytes.fromhex("7f" * 16 + "3a" * 16)
WRONG_KEY = bytes.fromhex("11" * 32)


class Intruder:
    """Another program on the same machine: its own UDP port, speaking as system 1."""

    def __init__(self, target: tuple[str, int], key: bytes | None = None) -> None:
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.sent = 0
        self.mav = mavlink2.MAVLink(self, srcSystem=1, srcComponent=1)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp(time.time())

    def write(self, data: bytes) -> None:
        self.sock.sendto(data, self.target)
        self.sent += 1

    def heard(self) -> int:
        """Datagrams the adapter sent to this port."""
        count = 0
        while True:
            try:
                self.sock.recv(65535)
            except (BlockingIOError, ConnectionRefusedError):
                return count
            count += 1

    def impersonate_px4(self, custom_mode: int = CUSTOM_MODE_POSCTL, armed: bool = False,
                        z_ned: float = -50.0, t_ms: int = 10**6) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        self.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base,
                                custom_mode, mavlink2.MAV_STATE_ACTIVE)
        self.mav.local_position_ned_send(t_ms, 10.0, 10.0, z_ned, 3.0, 3.0, 0.0)
        self.mav.command_ack_send(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_ACCEPTED)

    def close(self) -> None:
        self.sock.close()


FLOOD_SCRIPT = """
import pickle, select, socket, sys, time
host, port, rate, count = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
fd = int(sys.argv[5])
payloads = pickle.load(sys.stdin.buffer)
if fd >= 0:  # a spoofer: send from the peer's own socket, never read from it
    sock = socket.socket(fileno=fd)
else:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
sock.setblocking(False)
sent = heard = 0
start = time.monotonic()
while sent < count:
    try:
        sock.sendto(payloads[sent % len(payloads)], (host, port))
    except BlockingIOError:
        select.select([], [sock], [], 0.01)
        continue
    sent += 1
    while fd < 0:
        try:
            sock.recv(65535)
            heard += 1
        except (BlockingIOError, ConnectionRefusedError):
            break
    delay = start + sent / rate - time.monotonic()
    if delay > 0:
        select.select([], [], [], delay)
if fd >= 0:
    sock.detach()
print(sent, heard, time.monotonic() - start)
"""


def flood_from_another_program(target: tuple[str, int], payloads: list[bytes],
                               rate_hz: float, count: int,
                               from_socket: socket.socket | None = None
                               ) -> tuple[int, int, float]:
    """Another process (no shared GIL) sends `count` datagrams, `payloads` in turn, at up
    to `rate_hz`: returns (datagrams sent, datagrams the adapter sent back to it, seconds).
    `from_socket`: send from it (the peer's address, as a spoofer would) instead of a
    port of its own; then nothing is read back (heard is 0)."""
    fd = from_socket.fileno() if from_socket is not None else -1
    result = subprocess.run(
        [sys.executable, "-c", FLOOD_SCRIPT, target[0], str(target[1]), str(rate_hz),
         str(count), str(fd)], input=pickle.dumps(payloads), capture_output=True,
        timeout=count / rate_hz + 60, check=True, pass_fds=(fd,) if fd >= 0 else ())
    sent, heard, wall = result.stdout.split()
    return int(sent), int(heard), float(wall)


@pytest.fixture
def intruders() -> Iterator[Callable[..., Intruder]]:
    made: list[Intruder] = []

    def make(target: tuple[str, int], key: bytes | None = None) -> Intruder:
        made.append(Intruder(target, key))
        return made[-1]

    yield make
    for intruder in made:
        intruder.close()


def intruder_message(intruder: Intruder, kind: str) -> bytes:
    """One datagram of the PX4 impostor (packed by the intruder's own MAVLink)."""
    mav = intruder.mav
    if kind == "heartbeat":
        msg = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
            mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CUSTOM_MODE_POSCTL,
            mavlink2.MAV_STATE_ACTIVE, 3)
    elif kind == "position":
        msg = mavlink2.MAVLink_local_position_ned_message(10**6, 10.0, 10.0, -50.0, 3.0, 3.0, 0)
    else:
        msg = mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_DO_SET_MODE,
                                                  mavlink2.MAV_RESULT_ACCEPTED)
    return bytes(msg.pack(mav))


def adapter_address(vehicle: MavlinkVehicle) -> tuple[str, int]:
    address = vehicle.local_address
    assert address is not None
    return address


def setpoint_rate(peer: FakePx4, t0: float, t1: float) -> float:
    """Setpoints per second of the fake's clock that reached it within [t0, t1]."""
    times = [r.t for r in peer.setpoints(since=t0) if r.t <= t1]
    return len(times) / (t1 - t0)


def test_other_senders_cannot_take_the_link(fly, intruders) -> None:  # noqa: ANN001
    vehicle, peer = fly()
    take_off(vehicle)
    peer.speed = 1.0  # from here PX4's own pace: 50 setpoints a second of wall clock
    assert vehicle.peer_address == peer.address
    intruder = intruders(adapter_address(vehicle))
    rng = np.random.default_rng(1)
    # Junk, and a PX4 impostor: a HEARTBEAT saying POSCTL, a position 50 m up, an ack.
    impostor = [intruder_message(intruder, kind) for kind in ("heartbeat", "position", "ack")]
    payloads = [rng.bytes(int(rng.integers(1, 300))) if i % 4 == 0 else impostor[i % 4 - 1]
                for i in range(400)]
    t0 = peer.sim_time()
    # The probe: ~850 datagrams in 2 s.
    sent, heard, _ = flood_from_another_program(adapter_address(vehicle), payloads, 425.0, 850)
    t1 = peer.sim_time()
    assert sent == 850
    assert heard == 0  # not one reply went to the intruder
    assert wait_for(lambda: vehicle.stats.from_others >= sent, 2.0)
    assert vehicle.peer_address == peer.address
    state = vehicle.state()
    assert state.mode is FlightMode.HOLD, vehicle.error
    assert state.position[2] == pytest.approx(-peer.state.position_ned[2], abs=0.1)
    assert peer.state.custom_mode == CUSTOM_MODE_OFFBOARD
    assert setpoint_rate(peer, t0, t1) == pytest.approx(50.0, rel=0.1)


def test_a_flood_of_junk_keeps_the_setpoint_stream_and_offboard(fly) -> None:  # noqa: ANN001
    vehicle, peer = fly()
    take_off(vehicle)
    peer.speed = 1.0  # from here PX4's own pace: 50 setpoints a second of wall clock
    t0 = peer.sim_time()
    one_byte = [bytes([i]) for i in range(256)]
    sent, heard, wall = flood_from_another_program(adapter_address(vehicle), one_byte,
                                                   1000.0, 3000)
    t1 = peer.sim_time()
    # The flood: ~840 one-byte datagrams a second (a loaded machine sends fewer).
    assert sent == 3000 and sent / wall > 500
    assert setpoint_rate(peer, t0, t1) == pytest.approx(50.0, rel=0.1)
    gaps = np.diff([r.t for r in peer.setpoints(since=t0) if r.t <= t1])
    assert gaps.max() < 0.5  # PX4 would leave OFFBOARD after 1 s without one
    assert peer.state.custom_mode == CUSTOM_MODE_OFFBOARD
    assert vehicle.state().mode is FlightMode.HOLD
    assert heard == 0


# MAVLink 2 headers that announce 255-byte payloads, back to back: junk that the parser
# must work through message by message (several times the cost of random bytes).
HEADERS_JUNK = (bytes([0xFD, 255, 0, 0, 0, 1, 1, 0, 0, 0]) * 140)[:1400]


def test_junk_from_the_peers_own_address_keeps_the_stream_and_offboard(fly) -> None:  # noqa: ANN001
    """A spoofer sending from the peer's address is not dropped unread: every datagram
    is parsed. Parsing is bounded per I/O round (mavlink.RECEIVE_BUDGET_S), so the
    setpoints keep their rate while the junk is worked through, and nothing changes."""
    vehicle, peer = fly()
    take_off(vehicle)
    peer.speed = 1.0  # from here PX4's own pace: 50 setpoints a second of wall clock
    rng = np.random.default_rng(3)
    payloads = [HEADERS_JUNK, *(rng.bytes(int(rng.integers(200, 1400))) for _ in range(7))]
    bad = vehicle.stats.bad
    t0 = peer.sim_time()
    sent, _, _ = flood_from_another_program(adapter_address(vehicle), payloads, 300.0, 600,
                                            from_socket=peer._sock)  # noqa: SLF001
    t1 = peer.sim_time()
    assert sent == 600
    assert wait_for(lambda: vehicle.stats.bad - bad >= 600, 5.0)  # all of it parsed
    assert vehicle.stats.handler_errors == 0 and vehicle.io_alive
    assert vehicle.peer_address == peer.address
    assert vehicle.state().mode is FlightMode.HOLD, vehicle.error
    assert peer.state.custom_mode == CUSTOM_MODE_OFFBOARD
    assert setpoint_rate(peer, t0, t1) == pytest.approx(50.0, rel=0.1)
    gaps = np.diff([r.t for r in peer.setpoints(since=t0) if r.t <= t1])
    assert gaps.max() < 0.5


def test_a_backlog_is_handled_over_several_rounds_with_sends_between(
        fly, monkeypatch) -> None:  # noqa: ANN001
    """What one I/O round handles is bounded by time, not by what was read: with a budget
    of zero every datagram of a backlog gets a round of its own (the setpoints due are
    sent after each), and none is lost or reordered away."""
    from fan_core.vehicle import mavlink

    vehicle, peer = fly()
    take_off(vehicle)
    monkeypatch.setattr(mavlink, "RECEIVE_BUDGET_S", 0.0)
    before = vehicle.stats
    with vehicle._lock:  # noqa: SLF001 - hold the I/O thread while the backlog builds
        for _ in range(40):
            peer.inject(HEADERS_JUNK)
        time.sleep(0.1)  # the I/O thread has read (part of) it and waits for the lock
    assert wait_for(lambda: vehicle.stats.bad - before.bad >= 40 * 10, 5.0)  # 10 per datagram
    after = vehicle.stats
    assert after.datagrams - before.datagrams >= 40
    # A round per datagram at least (the old loop handled a whole read in one round).
    assert after.rounds - before.rounds >= 40
    assert vehicle.state().mode is FlightMode.HOLD and vehicle.io_alive


def test_junk_and_impostors_before_the_heartbeat_do_not_choose_the_peer(
        make_fake_px4, intruders) -> None:  # noqa: ANN001
    holder: dict[str, FakePx4] = {}
    vehicle = MavlinkVehicle(MavlinkSettings(connection="udpin:127.0.0.1:0"),
                             clock=lockstep_clock(holder))
    try:
        intruder = intruders(adapter_address(vehicle))
        other_system = mavlink2.MAVLink(intruder, srcSystem=2, srcComponent=1)
        gcs = mavlink2.MAVLink(intruder, srcSystem=1, srcComponent=190)
        for _ in range(20):
            intruder.write(b"\xfd\x09\x00")  # the start of a message, never finished
            other_system.heartbeat_send(2, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4)
            gcs.heartbeat_send(6, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            intruder.mav.heartbeat_send(6, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        assert wait_for(lambda: vehicle.stats.unclaimed >= 80, 2.0)
        assert vehicle.peer_address is None and not vehicle.connected
        assert intruder.heard() == 0
        peer = holder["peer"] = make_fake_px4(adapter_address(vehicle)[1])
        assert wait_for(lambda: vehicle.connected, 5.0)
        assert vehicle.peer_address == peer.address
    finally:
        vehicle.close()


def test_a_signed_link_ignores_unsigned_and_wrong_key_impostors(
        make_fake_px4, intruders, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setenv("FAN_TEST_KEY", KEY.hex())
    holder: dict[str, FakePx4] = {}
    vehicle = MavlinkVehicle(MavlinkSettings(connection="udpin:127.0.0.1:0",
                                             signing_key_env="FAN_TEST_KEY"),
                             clock=lockstep_clock(holder))
    try:
        unsigned = intruders(adapter_address(vehicle))
        wrong_key = intruders(adapter_address(vehicle), key=WRONG_KEY)
        for _ in range(10):
            unsigned.impersonate_px4()
            wrong_key.impersonate_px4()
        assert wait_for(lambda: vehicle.stats.unclaimed >= 20, 2.0)
        assert vehicle.peer_address is None
        peer = holder["peer"] = make_fake_px4(adapter_address(vehicle)[1], key=KEY)
        assert wait_for(lambda: vehicle.connected, 5.0)
        assert vehicle.peer_address == peer.address
        assert unsigned.heard() == 0 and wrong_key.heard() == 0
    finally:
        vehicle.close()


def forged_heartbeat(key: bytes, timestamp: int, link_id: int = 0) -> bytes:
    """A HEARTBEAT of system 1 / component 1, signed with `key` at `timestamp`."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    msg = mavlink2.MAVLink_heartbeat_message(2, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    return bytes(msg.pack(mav))


def test_codec_checks_the_signature_before_it_records_the_timestamp() -> None:
    codec = MavlinkCodec(None, 255, 190)
    codec.enable_signing(KEY, 0)
    now = signing_timestamp(time.time())
    assert [m.get_type() for m in codec.parse_datagram(forged_heartbeat(KEY, now))] == \
        ["HEARTBEAT"]
    # Wrong key, a timestamp ten days ahead: rejected, and it must leave no trace.
    future = now + 10 * 86400 * 100_000
    assert [m.get_type() for m in codec.parse_datagram(forged_heartbeat(WRONG_KEY, future))] \
        == ["BAD_DATA"]
    # The next genuine message is accepted (pymavlink 2.4.50 alone rejects it as old).
    assert [m.get_type() for m in codec.parse_datagram(forged_heartbeat(KEY, now + 10))] == \
        ["HEARTBEAT"]
    # Replay protection still works: an older genuine message is refused.
    assert [m.get_type() for m in codec.parse_datagram(forged_heartbeat(KEY, now + 5))] == \
        ["BAD_DATA"]
    assert codec.signing.goodsig_count == 2 and codec.signing.badsig_count == 2


def test_a_forged_future_timestamp_does_not_kill_a_signed_link(fly, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setenv("FAN_TEST_KEY", KEY.hex())
    vehicle, peer = fly(peer_key=KEY, signing_key_env="FAN_TEST_KEY")
    assert wait_for(lambda: vehicle.connected, 5.0)
    future = signing_timestamp(time.time()) + 10 * 86400 * 100_000
    # From the peer's own address, so that it reaches the parser: the attack.
    peer.inject(forged_heartbeat(WRONG_KEY, future))
    t0, good0 = peer.sim_time(), vehicle.stats.good_signatures
    assert wait_for(lambda: peer.sim_time() > t0 + 5.0, 10.0)
    stats = vehicle.stats
    assert stats.bad_signatures == 1
    # ~150 signed messages a second of the fake's clock keep arriving.
    assert stats.good_signatures - good0 > 100 * (peer.sim_time() - t0)
    assert vehicle.connected and not vehicle.link_lost
    assert vehicle.state().mode is FlightMode.DISARMED


def test_non_finite_commands_are_refused_and_the_vehicle_keeps_its_setpoint(fly) -> None:  # noqa: ANN001
    vehicle, peer = fly()
    take_off(vehicle)
    vehicle.send_velocity(VelocityCommand(0.0, np.array([0.0, 0.5, 0.0]), yaw=0.0))
    bad = [("velocity[0]", np.array([math.nan, 0.5, 0.0]), 0.0, 0.0),
           ("velocity[2]", np.array([0.0, 0.5, math.inf]), 0.0, 0.0),
           ("yaw", np.array([0.0, 0.5, 0.0]), math.nan, 0.0),
           ("yaw_rate", np.array([0.0, 0.5, 0.0]), None, math.inf)]
    for name, velocity, yaw, yaw_rate in bad:
        with pytest.raises(VehicleError, match=name.replace("[", r"\[")):
            vehicle.send_velocity(VelocityCommand(0.0, velocity, yaw=yaw, yaw_rate=yaw_rate))
    t0 = peer.sim_time()
    assert wait_for(lambda: peer.sim_time() > t0 + 0.3)
    sent = [r.msg for r in peer.setpoints(since=t0 + 0.05)]
    assert sent and all(math.isfinite(v) for sp in sent
                        for v in (sp.vx, sp.vy, sp.vz, sp.yaw, sp.yaw_rate))
    assert all(sp.vx == pytest.approx(0.5) and sp.vy == 0.0 for sp in sent)  # north, NED x
    assert vehicle.state().mode is FlightMode.VELOCITY


def test_a_second_adapter_on_a_bound_port_fails_with_address_in_use(fly) -> None:  # noqa: ANN001
    vehicle, peer = fly()
    assert wait_for(lambda: vehicle.connected, 5.0)
    port = adapter_address(vehicle)[1]
    with pytest.raises(VehicleError, match="address in use"):
        MavlinkVehicle(MavlinkSettings(connection=f"udpin:127.0.0.1:{port}"))
    # A program that asks for SO_REUSEADDR cannot share the port either.
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    with pytest.raises(OSError):
        other.bind(("127.0.0.1", port))
    other.close()
    t = peer.sim_time()
    assert wait_for(lambda: peer.sim_time() > t + 4.0)
    assert vehicle.connected and not vehicle.link_lost  # the first adapter kept its traffic


def test_udpout_listens_to_its_destination_only(make_fake_px4, intruders) -> None:  # noqa: ANN001
    holder: dict[str, FakePx4] = {}
    peer = holder["peer"] = make_fake_px4(None)  # answers whoever speaks first
    vehicle = MavlinkVehicle(MavlinkSettings(connection=f"udpout:127.0.0.1:{peer.address[1]}"),
                             clock=lockstep_clock(holder))
    try:
        assert wait_for(lambda: vehicle.connected, 5.0)  # bound once it spoke first
        intruder = intruders(adapter_address(vehicle))
        for _ in range(20):
            intruder.impersonate_px4()
        assert wait_for(lambda: vehicle.stats.from_others >= 60, 2.0)
        assert vehicle.peer_address == peer.address and intruder.heard() == 0
        take_off(vehicle, 1.0)
    finally:
        vehicle.close()
