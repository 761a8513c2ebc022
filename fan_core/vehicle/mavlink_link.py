"""Byte transports for the MAVLink adapter: UDP (SITL, telemetry over IP) and serial.

Connection strings (the same spelling as pymavlink/MAVProxy):
  udpin:HOST:PORT     listen on HOST:PORT, answer whoever talks to us (PX4 SITL's
                      offboard link sends to 14540; bind 127.0.0.1 unless the
                      vehicle is on another machine)
  udpout:HOST:PORT    send to HOST:PORT from an ephemeral local port
  serial:DEVICE:BAUD  a serial device (USB, telemetry radio), e.g. serial:/dev/ttyACM0:57600

pymavlink's own connection classes keep module-level state (dialect, link ids,
MAVLINK20 in os.environ); these small transports keep the adapter self-contained.
"""

from __future__ import annotations

import os
import select
import socket
import termios
import time
import tty
from dataclasses import dataclass
from typing import Protocol

CONNECTION_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD"
_MAX_DATAGRAM = 65535
_SERIAL_WRITE_TIMEOUT_S = 0.2  # a stalled port must not block the setpoint thread


class Link(Protocol):
    def read(self, timeout_s: float) -> bytes:
        """Bytes received within `timeout_s` (empty when none arrived)."""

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
    """UDP in either direction; `udpin` replies to the address that last sent to it."""

    def __init__(self, spec: ConnectionSpec) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._peer: tuple[str, int] | None = None
        try:
            if spec.kind == "udpin":
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((spec.host, spec.port))
            else:
                self._peer = (socket.gethostbyname(spec.host), spec.port)
        except OSError as exc:
            self._sock.close()
            raise OSError(f"cannot open UDP {spec.kind}:{spec.host}:{spec.port}: {exc} "
                          f"(is another program bound to the port?)") from exc
        self._sock.setblocking(False)

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def read(self, timeout_s: float) -> bytes:
        ready, _, _ = select.select([self._sock], [], [], max(timeout_s, 0.0))
        if not ready:
            return b""
        chunks = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, ConnectionRefusedError):
                break
            chunks.append(data)
            if self._peer is None or self._peer != addr:
                self._peer = addr
        return b"".join(chunks)

    def write(self, data: bytes) -> None:
        if self._peer is None:
            return  # udpin before the vehicle spoke: nobody to answer yet
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            pass  # a lost datagram is what UDP promises; link loss is detected by heartbeats

    def close(self) -> None:
        self._sock.close()


class SerialLink:
    """A raw 8N1 serial port through termios (POSIX), no extra dependency."""

    def __init__(self, device: str, baud: int) -> None:
        try:
            self._fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise OSError(f"cannot open serial device {device!r}: {exc} (check the path, "
                          f"and that your user may use it, e.g. group dialout)") from exc
        speed = getattr(termios, f"B{baud}")
        tty.setraw(self._fd)
        attrs = termios.tcgetattr(self._fd)
        attrs[2] = (attrs[2] & ~termios.CRTSCTS) | termios.CLOCAL | termios.CREAD
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._fd, termios.TCSANOW, attrs)

    def read(self, timeout_s: float) -> bytes:
        ready, _, _ = select.select([self._fd], [], [], max(timeout_s, 0.0))
        if not ready:
            return b""
        try:
            return os.read(self._fd, 4096)
        except BlockingIOError:
            return b""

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
