"""PX4 through MAVLink: the same `Vehicle` for PX4 SITL (lockstep) and for real hardware.

`MavlinkVehicle` is a thin shell: one I/O thread owns the link, keeps the peer, decodes
what arrives into `Telemetry` and runs the pure `OffboardMachine` (offboard.py: phases,
clocks, setpoints), sending whatever its `step()` returns. The public methods only change
what is asked and return (the `Vehicle` contract in base.py).

Who is listened to (docs/hardware.md, "Trust model")
- UDP: the peer is the address in a `udpout:` connection string, or, for `udpin:`, the
  sender of the first valid HEARTBEAT of the autopilot (`target_system` /
  `target_component`, CRC-checked and, with signing, signature-verified). Datagrams from
  any other sender are dropped unread: no reply-address change, no telemetry, no mode
  change. After link loss the peer is forgotten and chosen again the same way.
- Bad CRC, unknown messages, failed signatures and non-finite telemetry are dropped; a
  forged signature cannot poison the replay protection (mavlink_codec.py).

Reactions (see docs/px4.md)
- No HEARTBEAT from the autopilot for `heartbeat_timeout_s`: the link is lost; the
  adapter reports FAILSAFE and stops commanding. PX4 sees the setpoint stream stop and,
  after COM_OF_LOSS_T, does what COM_OBL_RC_ACT says (the SITL launcher sets Hold).
- PX4 leaves OFFBOARD (pilot switch, PX4 failsafe) or disarms while the adapter flies:
  FAILSAFE, latched; the adapter never fights the pilot or the autopilot. Only an
  explicit hold(), takeoff() or land() commands the vehicle again.
- A velocity command older than `command_timeout_s` (vehicle clock) becomes a hover.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from fan_core.types import VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle
from fan_core.vehicle.frames import ned_to_enu, quat_ned_frd_to_enu_flu
from fan_core.vehicle.mavlink_codec import MavlinkCodec
from fan_core.vehicle.mavlink_link import (
    Address,
    Datagram,
    Link,
    UdpLink,
    open_link,
    parse_connection,
)
from fan_core.vehicle.mavlink_settings import (
    MavlinkSettings,
    MavlinkSettingsError,
    load_signing_key,
)
from fan_core.vehicle.offboard import OffboardMachine, Phase
from fan_core.vehicle.telemetry import Telemetry, is_autopilot_heartbeat

__all__ = ["LinkStats", "MavlinkSettings", "MavlinkSettingsError", "MavlinkVehicle",
           "load_signing_key"]

log = logging.getLogger(__name__)

# Wall time one I/O round spends on what arrived before it sends what is due. Parsing is
# pymavlink's pure Python (up to ~0.1 ms for a datagram of junk, more for big ones): a
# backlog from the peer's address (or from anyone before the peer is chosen) would
# otherwise hold the setpoints back until all of it was parsed. What is left over waits,
# in arrival order, for the next round; the socket is read again once it is gone.
RECEIVE_BUDGET_S = 0.002
# Telemetry samples kept for `states_since`: one per attitude or position message, about
# 2 s of PX4's default streams (ATTITUDE and LOCAL_POSITION_NED at 50-250 Hz each).
_SAMPLED = ("ATTITUDE", "LOCAL_POSITION_NED")
_SAMPLES_KEPT = 512


@dataclass
class LinkStats:
    """What the I/O thread received, by fate (counts since the adapter started)."""

    datagrams: int = 0  # UDP datagrams (or serial chunks) read
    from_others: int = 0  # UDP datagrams dropped unread: not from the peer
    unclaimed: int = 0  # udpin before a peer: datagrams without a valid autopilot HEARTBEAT
    messages: int = 0  # messages from the autopilot, handed to telemetry
    bad: int = 0  # BAD_DATA: bad CRC, bad signature, junk
    foreign: int = 0  # valid messages from another system/component
    handler_errors: int = 0  # exceptions while handling a message (a bug: logged)
    rounds: int = 0  # I/O rounds: each handles at most RECEIVE_BUDGET_S of input, then sends
    good_signatures: int = 0  # with signing: messages whose signature verified
    bad_signatures: int = 0  # with signing: forged, wrong key or replayed


class MavlinkVehicle(Vehicle):
    """A PX4 vehicle over MAVLink (UDP for SITL/IP telemetry, serial for radios/USB)."""

    def __init__(self, settings: MavlinkSettings | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._settings = settings or MavlinkSettings()
        self._clock = clock
        key = load_signing_key(self._settings)
        self._link: Link = open_link(parse_connection(self._settings.connection))
        s = self._settings
        self._codec = MavlinkCodec(self._link, s.source_system or s.target_system,
                                   s.source_component)
        if key is not None:
            self._codec.enable_signing(key, s.signing_link_id)
        self._lock = threading.Lock()
        self._progress = threading.Condition(self._lock)  # notified after each I/O round
        self._telemetry = Telemetry(extrapolate_s=s.extrapolate_s)
        self._machine = OffboardMachine(s)
        self._stats = LinkStats()
        self._samples: deque[VehicleState] = deque(maxlen=_SAMPLES_KEPT)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink-vehicle", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- public API

    @property
    def settings(self) -> MavlinkSettings:
        return self._settings

    @property
    def local_address(self) -> Address | None:
        """The bound UDP address (host, port), e.g. to find an ephemeral port; None on serial."""
        return self._link.local_address if isinstance(self._link, UdpLink) else None

    @property
    def peer_address(self) -> Address | None:
        """The UDP address listened to and answered (None: serial, or udpin before a peer)."""
        with self._lock:
            return self._link.peer if isinstance(self._link, UdpLink) else None

    @property
    def stats(self) -> LinkStats:
        with self._lock:
            signing = self._codec.signing
            return LinkStats(**{**vars(self._stats), "good_signatures": signing.goodsig_count,
                                "bad_signatures": signing.badsig_count})

    @property
    def io_alive(self) -> bool:
        """The I/O thread runs (False only after close())."""
        return self._thread.is_alive()

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._telemetry.heartbeat_clock is not None and not self._machine.link_lost

    @property
    def link_lost(self) -> bool:
        with self._lock:
            return self._machine.link_lost

    @property
    def ready(self) -> bool:
        """A valid local position, and PX4's pre-arm checks pass (where it reports them)."""
        with self._lock:
            tel = self._telemetry
            return tel.ready(tel.vehicle_now(self._clock())) and tel.prearm_ok is not False

    @property
    def error(self) -> str | None:
        """Why the last request failed or why the adapter is in FAILSAFE (None if all is well)."""
        with self._lock:
            return self._machine.error

    @property
    def phase(self) -> Phase:
        with self._lock:
            return self._machine.phase

    @property
    def autopilot_mode(self) -> int:
        """PX4's custom_mode as last reported (fan_core.vehicle.px4 decodes it)."""
        with self._lock:
            return self._telemetry.custom_mode

    def wait_for_vehicle_time(self, t: float, timeout_s: float) -> bool:
        """Block (at most `timeout_s`, wall clock) until telemetry stamped `t` or later
        (vehicle clock) has been handled and the setpoints due by then are sent.

        For lockstep simulation, where the simulator can otherwise run ahead of this
        thread: calling it every few steps bounds how late, in simulated time, PX4 gets
        its setpoints, whatever the machine's load. False on timeout.
        """
        with self._progress:
            return self._progress.wait_for(
                lambda: (self._telemetry.vehicle_time or -1.0) >= t, timeout_s)

    def state(self) -> VehicleState:
        with self._lock:
            return self._state()

    def states_since(self, t: float) -> list[VehicleState]:
        with self._lock:
            return [s for s in self._samples if s.timestamp > t]

    def _state(self) -> VehicleState:
        tel = self._telemetry
        return VehicleState(
            timestamp=tel.vehicle_time or 0.0,
            position=self._machine.position_enu(tel),
            velocity=ned_to_enu(tel.velocity_ned),
            quaternion=quat_ned_frd_to_enu_flu(tel.quaternion_ned_frd),
            mode=self._machine.mode(tel),
        )

    def _sample(self) -> None:
        """Keep the state after an attitude or position message (`states_since`)."""
        if self._telemetry.vehicle_time is None:
            return
        sample = self._state()
        if not self._samples or sample.timestamp > self._samples[-1].timestamp:
            self._samples.append(sample)

    def takeoff(self, altitude_m: float) -> None:
        with self._lock:
            self._machine.takeoff(altitude_m, self._clock(), self._telemetry)

    def send_velocity(self, command: VelocityCommand) -> None:
        with self._lock:
            self._machine.command_velocity(command, self._clock(), self._telemetry)

    def hold(self) -> None:
        with self._lock:
            self._machine.hold(self._clock(), self._telemetry)

    def land(self) -> None:
        with self._lock:
            self._machine.land(self._clock(), self._telemetry)

    def fail(self, reason: str) -> None:
        """Stop commanding now, as on link loss (FAILSAFE, latched; `hold()` recovers)."""
        with self._lock:
            self._machine.fail(reason, self._clock(), self._telemetry)

    def close(self) -> None:
        if self._stop.is_set():
            return
        with self._lock:
            self._send(self._machine.close_messages(self._clock(), self._telemetry))
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._link.close()

    # ---------------------------------------------------------------- I/O thread

    def _run(self) -> None:
        poll_s = 0.25 / self._settings.setpoint_rate_hz
        pending: deque[Datagram] = deque()  # read, not yet handled: at most one read's worth
        while not self._stop.is_set():
            if not pending:
                try:
                    pending.extend(self._link.read(poll_s))
                except OSError as exc:
                    with self._lock:
                        self._machine.flight.error = f"link read failed: {exc}"
                    time.sleep(poll_s)
                    continue
            with self._lock:
                deadline = time.monotonic() + RECEIVE_BUDGET_S
                while pending:
                    self._receive(pending.popleft())
                    if time.monotonic() >= deadline:
                        break
                self._round()
                self._stats.rounds += 1
                self._progress.notify_all()
            if pending:
                time.sleep(0)  # a caller waiting for the lock gets it before the next round

    def _round(self) -> None:
        was_lost = self._machine.link_lost
        self._send(self._machine.step(self._clock(), self._telemetry))
        if self._machine.link_lost and not was_lost and isinstance(self._link, UdpLink):
            self._link.forget_peer()  # the next valid autopilot HEARTBEAT picks it again

    def _receive(self, datagram: Datagram) -> None:
        stats = self._stats
        stats.datagrams += 1
        link = self._link
        if datagram.source is None:  # a byte stream: no sender to check
            messages = self._codec.parse_stream(datagram.data)
        else:
            assert isinstance(link, UdpLink)
            if link.peer is not None and datagram.source != link.peer:
                stats.from_others += 1
                return
            messages = self._codec.parse_datagram(datagram.data)
            if link.peer is None:
                s = self._settings
                if not any(is_autopilot_heartbeat(m, s.target_system, s.target_component)
                           for m in messages):
                    stats.unclaimed += 1
                    return
                link.choose_peer(datagram.source)
                log.info("MAVLink: listening to the autopilot at %s:%d", *datagram.source)
        for msg in messages:
            self._handle(msg)

    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        stats, s = self._stats, self._settings
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
            stats.bad += 1
            return
        if msg.get_srcSystem() != s.target_system or msg.get_srcComponent() != s.target_component:
            stats.foreign += 1
            return
        stats.messages += 1
        now = self._clock()
        try:
            self._telemetry.update(msg, now)
            self._machine.receive(msg, now, self._telemetry)
            if kind in _SAMPLED:
                self._sample()
        except Exception:  # noqa: BLE001 - the I/O thread must keep streaming; tests count these
            stats.handler_errors += 1
            log.exception("MAVLink: error while handling %s", kind)

    def _send(self, messages: list[mavlink2.MAVLink_message]) -> None:
        for msg in messages:
            self._codec.send(msg)
