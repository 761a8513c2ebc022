"""Fixtures for the sitl tests: the default scenario, a World with external motors, and a
scripted PX4 simulator_mavlink client (connects to the bridge, records what it sends,
answers HIL_SENSOR with HIL_ACTUATOR_CONTROLS when told to)."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

os.environ.setdefault("MUJOCO_GL", "egl")

from fan_sim.scenario import load_scenario  # noqa: E402
from fan_sim.world import World  # noqa: E402
from sitl.bridge import BridgeSettings, Px4Bridge  # noqa: E402
from sitl.sensors import NoiseModel  # noqa: E402

TEST_INSTANCE = 37  # port 4597: clear of a real PX4 SITL on 4560


class FakePx4Client:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav = mavlink2.MAVLink(self, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.messages: list[mavlink2.MAVLink_message] = []
        self.answer: np.ndarray | None = None  # controls to answer each HIL_SENSOR with
        self.answer_delay_s = 0.0
        self.armed = True
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)

    def send_controls(self, controls: np.ndarray, time_usec: int) -> None:
        values = [float(c) for c in controls] + [0.0] * (16 - len(controls))
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        self.mav.hil_actuator_controls_send(time_usec, values, mode, 1)

    def of_type(self, kind: str) -> list[mavlink2.MAVLink_message]:
        with self._lock:
            return [m for m in self.messages if m.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self.sock.close()
        self._thread.join(timeout=2.0)

    def _run(self) -> None:
        self.sock.settimeout(0.05)
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, OSError):
                continue
            if not data:
                return
            for msg in self.mav.parse_buffer(data) or ():
                with self._lock:
                    self.messages.append(msg)
                if msg.get_type() == "HIL_SENSOR" and self.answer is not None:
                    if self.answer_delay_s:
                        time.sleep(self.answer_delay_s)
                    self.send_controls(self.answer, msg.time_usec)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("rc_car")


@pytest.fixture
def world(scenario) -> Iterator[World]:
    w = World(scenario, external_motors=True, segmentation=False)
    yield w
    w.close()


@pytest.fixture
def link(world: World) -> Iterator[Callable[..., tuple[Px4Bridge, FakePx4Client]]]:
    made = []

    def connect(noise: NoiseModel | None = None, **kwargs):
        settings = BridgeSettings(instance=TEST_INSTANCE, noise=noise or NoiseModel.none(),
                                  **kwargs)
        bridge = Px4Bridge(world, settings)
        client = FakePx4Client(settings.port)
        bridge.accept(5.0)
        made.append((bridge, client))
        return bridge, client

    yield connect
    for bridge, client in made:
        client.close()
        bridge.close()
