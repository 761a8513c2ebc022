"""Byte transports for the MAVLink adapter: UDP (SITL, telemetry over IP) and serial.

Connection strings (the same spelling as pymavlink/MAVProxy):
  udpin:HOST:PORT     listen on HOST:PORT (PX4 SITL's offboard link sends to 14540; bind
                      127.0.0.1 unless the vehicle is on another machine); the adapter
                      answers the sender of the first valid autopilot HEARTBEAT, its peer
  udpout:HOST:PORT    send to HOST:PORT from an ephemeral local port; only HOST:PORT is
                      listened to
  serial:DEVICE:BAUD  a serial device (USB, telemetry radio), e.g. serial:/dev/ttyACM0:57600
`udp:HOST:PORT` (and MAVSDK's `udp://HOST:PORT`) is refused: pymavlink and MAVSDK read it
as listen, other tools as send, and a vehicle link must say which it is (the error names
udpin: and udpout: as the fix).

UDP is read as datagrams with their source, so that the adapter can drop whatever does
not come from its peer before parsing it (see docs/hardware.md, "Trust model").

pymavlink's own connection classes keep module-level state (dialect, link ids,
MAVLINK20 in os.environ); these small transports keep the adapter self-contained.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import termios
import time
import tty
from dataclasses import dataclass
from typing import Protocol

from fan_core.vehicle.base import VehicleError

CONNECTION_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD"
_MAX_DATAGRAM = 65535
# One read returns at most this many datagrams, and stops draining the socket after
# READ_BUDGET_S (the rest waits for the next read), so that a flood never starves the
# setpoint stream: the I/O thread gets back to its schedule between reads. The time bound
# matters where the count does not: each recvfrom releases the GIL, and on a busy process
# (the follower's own thread) taking it back can cost milliseconds per datagram.
MAX_DATAGRAMS_PER_READ = 256
READ_BUDGET_S = 0.002
_SERIAL_WRITE_TIMEOUT_S = 0.2  # a stalled port must not block the setpoint thread


Address = tuple[str, int]


@dataclass(frozen=True)
class Datagram:
    """Bytes as they arrived: one UDP datagram and its sender, or a chunk of a byte
    stream (serial, `source` None) that may end inside a message."""

    data: bytes
    source: Address | None = None


class Link(Protocol):
    def read(self, timeout_s: float) -> list[Datagram]:
        """What arrived within `timeout_s` (empty when nothing did)."""

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class ConnectionSpec:
    kind: str  # "udpin", "udpout" or "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


def parse_connection(url: str) -> ConnectionSpec:
    """Parse a connection string; errors name the string and the accepted forms."""
    kind, _, rest = url.partition(":")
    if kind == "udp":
        host, _, port = rest.removeprefix("//").rpartition(":")
        port = port if port.isdigit() else "PORT"
        raise ValueError(
            f"connection {url!r}: 'udp:' does not say which way the link goes (pymavlink "
            f"and MAVSDK listen, other tools send); write udpin:{host or '127.0.0.1'}:{port} "
            f"to listen for the vehicle (PX4 SITL, a router forwarding to this machine) or "
            f"udpout:{host or 'VEHICLE_HOST'}:{port} to send to the vehicle's address "
            f"(docs/hardware.md, \"The link\")")
    if kind in ("udpin", "udpout"):
        host, sep, port_text = rest.rpartition(":")
        lowest = 0 if kind == "udpin" else 1  # udpin port 0: any free port (tests)
        if not sep or not port_text.isdigit() or not lowest <= int(port_text) < 65536:
            raise ValueError(f"connection {url!r}: expected {kind}:HOST:PORT with a port "
                             f"in {lowest}..65535 (accepted forms: {CONNECTION_FORMS})")
        if kind == "udpout" and not host:
            raise ValueError(f"connection {url!r}: udpout needs a destination host, "
                             f"e.g. udpout:192.168.1.10:14550")
        return ConnectionSpec(kind, host=host or "127.0.0.1", port=int(port_text))
    if kind == "serial":
        device, sep, baud_text = rest.rpartition(":")
        if not sep or not device or not baud_text.isdigit():
            raise ValueError(f"connection {url!r}: expected serial:DEVICE:BAUD, "
                             f"e.g. serial:/dev/ttyUSB0:57600")
        baud = int(baud_text)
        if not hasattr(termios, f"B{baud}"):
            raise ValueError(f"connection {url!r}: baud rate {baud} is not a standard rate "
                             f"(use e.g. 57600, 115200, 921600)")
        return ConnectionSpec(kind, device=device, baud=baud)
    raise ValueError(f"connection {url!r}: unknown kind {kind!r}; accepted forms: "
                     f"{CONNECTION_FORMS}")


def open_link(spec: ConnectionSpec) -> Link:
    if spec.kind == "serial":
        return SerialLink(spec.device, spec.baud)
    return UdpLink(spec)


class UdpLink:
    """UDP in either direction, with one peer: the only sender listened to and answered.

    udpout: the peer is the destination, fixed. udpin: no peer until the adapter chooses
    one (`choose_peer`, on the first valid autopilot HEARTBEAT); until then nothing is sent.
    There is no SO_REUSEADDR: a second program on the same udpin port is an error, never a
    silent split of the traffic.
    """

    def __init__(self, spec: ConnectionSpec) -> None:
        where = f"{spec.kind}:{spec.host}:{spec.port}"
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peer: Address | None = None
        self._peer_fixed = spec.kind == "udpout"
        try:
            if spec.kind == "udpin":
                self._sock.bind((spec.host, spec.port))
            else:
                self._peer = (socket.gethostbyname(spec.host), spec.port)
        except OSError as exc:
            self._sock.close()
            raise VehicleError(_open_error(where, exc)) from exc
        self._sock.setblocking(False)

    @property
    def local_address(self) -> Address:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def peer(self) -> Address | None:
        return self._peer

    @property
    def peer_fixed(self) -> bool:
        """True when the connection string names the peer (udpout)."""
        return self._peer_fixed

    def choose_peer(self, address: Address) -> None:
        if not self._peer_fixed:
            self._peer = address

    def forget_peer(self) -> None:
        """udpin: listen for a new peer (after link loss); udpout keeps its peer."""
        if not self._peer_fixed:
            self._peer = None

    def read(self, timeout_s: float, budget_s: float = READ_BUDGET_S) -> list[Datagram]:
        """What arrived within `timeout_s`: at least one datagram when any did, then what
        else is queued, up to MAX_DATAGRAMS_PER_READ or until `budget_s` has passed."""
        ready, _, _ = select.select([self._sock], [], [], max(timeout_s, 0.0))
        if not ready:
            return []
        datagrams: list[Datagram] = []
        deadline = time.monotonic() + budget_s
        while len(datagrams) < MAX_DATAGRAMS_PER_READ:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                break
            datagrams.append(Datagram(data, (str(addr[0]), int(addr[1]))))
            if time.monotonic() >= deadline:
                break
        return datagrams

    def write(self, data: bytes) -> None:
        if self._peer is None:
            return  # udpin before the vehicle spoke: nobody to answer yet
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            pass  # a lost datagram is what UDP promises; link loss is detected by heartbeats

    def close(self) -> None:
        self._sock.close()


def _open_error(where: str, exc: OSError) -> str:
    if exc.errno == errno.EADDRINUSE:
        return (f"cannot listen on UDP {where}: address in use (another adapter, QGroundControl "
                f"or mavlink-router is bound to it); stop it or use another port")
    if isinstance(exc, socket.gaierror):
        return f"cannot resolve the host of {where}: {exc.strerror}; check the address"
    return f"cannot open UDP {where}: {exc.strerror or exc}"


class SerialLink:
    """A raw 8N1 serial port through termios (POSIX), no extra dependency."""

    def __init__(self, device: str, baud: int) -> None:
        try:
            self._fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise VehicleError(f"cannot open serial device {device!r}: {exc} (check the path, "
                          f"and that your user may use it, e.g. group dialout)") from exc
        speed = getattr(termios, f"B{baud}")
        tty.setraw(self._fd)
        attrs = termios.tcgetattr(self._fd)
        attrs[2] = (attrs[2] & ~termios.CRTSCTS) | termios.CLOCAL | termios.CREAD
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._fd, termios.TCSANOW, attrs)

    def read(self, timeout_s: float) -> list[Datagram]:
        ready, _, _ = select.select([self._fd], [], [], max(timeout_s, 0.0))
        if not ready:
            return []
        try:
            return [Datagram(os.read(self._fd, 4096))]
        except BlockingIOError:
            return []

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + _SERIAL_WRITE_TIMEOUT_S
        while view and time.monotonic() < deadline:
            try:
                view = view[os.write(self._fd, view):]
            except BlockingIOError:
                select.select([], [self._fd], [], 0.05)
        # What did not fit in time is dropped, as on a lossy radio: the next setpoint follows.

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1
