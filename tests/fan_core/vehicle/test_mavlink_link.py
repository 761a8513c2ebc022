"""The adapter's byte transports: connection strings, and how much one UDP read takes."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest

from fan_core.vehicle.mavlink_link import (
    MAX_DATAGRAMS_PER_READ,
    ConnectionSpec,
    UdpLink,
    parse_connection,
)


@pytest.mark.parametrize("url,spec", [
    ("udpin:127.0.0.1:14540", ConnectionSpec("udpin", "127.0.0.1", 14540)),
    ("udpin::14540", ConnectionSpec("udpin", "127.0.0.1", 14540)),  # localhost by default
    ("udpin:0.0.0.0:0", ConnectionSpec("udpin", "0.0.0.0", 0)),
    ("udpout:192.168.1.10:14550", ConnectionSpec("udpout", "192.168.1.10", 14550)),
    ("serial:/dev/ttyUSB0:57600", ConnectionSpec("serial", device="/dev/ttyUSB0", baud=57600)),
])
def test_connection_strings(url: str, spec: ConnectionSpec) -> None:
    assert parse_connection(url) == spec


@pytest.mark.parametrize("url,listen,send", [
    ("udp:127.0.0.1:14540", "udpin:127.0.0.1:14540", "udpout:127.0.0.1:14540"),
    ("udp:0.0.0.0:14550", "udpin:0.0.0.0:14550", "udpout:0.0.0.0:14550"),
    ("udp://:14540", "udpin:127.0.0.1:14540", "udpout:VEHICLE_HOST:14540"),  # MAVSDK's form
    ("udp:", "udpin:127.0.0.1:PORT", "udpout:VEHICLE_HOST:PORT"),
])
def test_udp_without_a_direction_is_refused_naming_both_fixes(url: str, listen: str,
                                                              send: str) -> None:
    """pymavlink reads udp: as listen, other tools as send: a vehicle link says which."""
    with pytest.raises(ValueError) as err:
        parse_connection(url)
    text = str(err.value)
    assert f"connection {url!r}" in text
    assert f"write {listen} to listen" in text and f"or {send} to send" in text


@pytest.fixture
def queued() -> Iterator[tuple[UdpLink, socket.socket]]:
    """A udpin link on a free port and a sender bound beside it."""
    link = UdpLink(parse_connection("udpin:127.0.0.1:0"))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    yield link, sender
    sender.close()
    link.close()


def _send(link: UdpLink, sender: socket.socket, count: int) -> None:
    for k in range(count):
        sender.sendto(k.to_bytes(2, "big"), link.local_address)
    time.sleep(0.05)  # loopback delivers at once; give a loaded machine a moment


def test_a_read_stops_draining_when_its_time_budget_is_spent(
        queued: tuple[UdpLink, socket.socket]) -> None:
    """A spent budget still returns one datagram (progress), and leaves the rest queued,
    in order, for the next reads: nothing is lost."""
    link, sender = queued
    _send(link, sender, 40)
    got = [link.read(1.0, budget_s=0.0) for _ in range(40)]
    assert [len(batch) for batch in got] == [1] * 40
    assert [int.from_bytes(b[0].data, "big") for b in got] == list(range(40))
    assert got[0][0].source == sender.getsockname()
    assert link.read(0.0, budget_s=0.0) == []


def test_a_read_with_time_left_takes_what_is_queued_up_to_its_count_bound(
        queued: tuple[UdpLink, socket.socket]) -> None:
    link, sender = queued
    _send(link, sender, 40)
    batch = link.read(1.0, budget_s=10.0)
    assert [int.from_bytes(d.data, "big") for d in batch] == list(range(40))


def test_a_read_takes_at_most_its_count_bound(queued: tuple[UdpLink, socket.socket]) -> None:
    link, sender = queued
    link._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)  # noqa: SLF001 - room for them all
    _send(link, sender, MAX_DATAGRAMS_PER_READ + 10)
    assert len(link.read(1.0, budget_s=10.0)) == MAX_DATAGRAMS_PER_READ
    assert len(link.read(1.0, budget_s=10.0)) == 10
