"""Fixtures for the vehicle adapter tests: a scripted PX4 (fake_px4.FakePx4) per test."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from tests.fan_core.vehicle.fake_px4 import FakePx4


@pytest.fixture
def make_fake_px4() -> Iterator[Callable[..., FakePx4]]:
    peers: list[FakePx4] = []

    def make(adapter_port: int, **kwargs: object) -> FakePx4:
        peer = FakePx4(adapter_port, **kwargs)  # type: ignore[arg-type]
        peers.append(peer)
        return peer

    yield make
    for peer in peers:
        peer.close()
