"""Fixtures for the vehicle adapter tests: scripted PX4s (fake_px4.FakePx4) and adapters
connected to them over loopback UDP, all closed after each test."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

from fan_core.vehicle.mavlink import MavlinkSettings, MavlinkVehicle
from tests.fan_core.vehicle.fake_px4 import FakePx4, lockstep_clock


@pytest.fixture
def make_fake_px4() -> Iterator[Callable[..., FakePx4]]:
    peers: list[FakePx4] = []

    def make(adapter_port: int | None, **kwargs: object) -> FakePx4:
        peer = FakePx4(adapter_port, **kwargs)  # type: ignore[arg-type]
        peers.append(peer)
        return peer

    yield make
    for peer in peers:
        peer.close()


@pytest.fixture
def fly(make_fake_px4: Callable[..., FakePx4]
        ) -> Iterator[Callable[..., tuple[MavlinkVehicle, FakePx4]]]:
    """connect(lockstep=True, peer_key=None, speed=4.0, **settings) -> (adapter, fake PX4):
    an adapter on udpin:127.0.0.1:<free port> and a fake PX4 talking to it; under
    lockstep the adapter's clock is the fake's simulated time."""
    vehicles: list[MavlinkVehicle] = []

    def connect(lockstep: bool = True, peer_key: bytes | None = None, speed: float = 4.0,
                **settings: object) -> tuple[MavlinkVehicle, FakePx4]:
        holder: dict[str, FakePx4] = {}
        vehicle = MavlinkVehicle(
            MavlinkSettings(connection="udpin:127.0.0.1:0", **settings),  # type: ignore[arg-type]
            clock=lockstep_clock(holder) if lockstep else time.monotonic)
        vehicles.append(vehicle)
        address = vehicle.local_address
        assert address is not None
        peer = make_fake_px4(address[1], key=peer_key, speed=speed)
        holder["peer"] = peer
        return vehicle, peer

    yield connect
    for vehicle in vehicles:
        vehicle.close()
