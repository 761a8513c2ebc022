"""PX4 SITL in the loop for one run: the bridge, the PX4 process and the MAVLink vehicle.

    world = World(scenario, external_motors=True)   # any sitl.port.SimulatorPort
    with Px4Session(world, out_dir / "px4", px4_build_dir) as session:
        session.vehicle.takeoff(4.0)          # a fan_core Vehicle, like world.vehicle
        while ...:
            session.step()                    # one physics step, in lockstep with PX4
            ...                               # render, perceive, command as usual

fan_sim finds this class through the `fan.vehicles` entry point `px4` (pyproject.toml),
so that it need not import sitl; sitl reaches the simulator only through the port.

`Px4Session(..., adapter=False)` serves PX4 to programs outside this process instead
(`fan sim`: the follower, MAVSDK or QGroundControl on PX4's usual UDP ports): no MAVLink
vehicle here, no warm-up; `launch=False` starts no PX4 but waits for one started
elsewhere to connect to the simulator port (no build folder needed then).

Entering the session starts PX4 (airframe 10016 none_iris, working directory
`out_dir`), lets it connect, and steps the world with the vehicle on the ground until
PX4's estimator has a valid position and its pre-arm checks pass. Then it resets the
world to t = 0 (the scenario starts from the beginning; PX4's clock goes on, see
`Px4Bridge.rebase`). Leaving it (normally, on an error or on Ctrl-C) asks the vehicle
to land if it is flying, stops PX4 and closes the sockets.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from types import TracebackType

from fan_core.vehicle.mavlink import MavlinkSettings, MavlinkVehicle
from sitl.bridge import BridgeError, BridgeSettings, Px4Bridge
from sitl.launcher import Px4Process, find_build_dir
from sitl.port import SimulatorPort

log = logging.getLogger(__name__)

OFFBOARD_BASE_PORT = 14540  # PX4's onboard MAVLink link sends to 14540 + instance
# The adapter's thread may fall at most this far (PX4 time) behind the simulation before
# `step()` waits for it, checked every SYNC_EVERY steps: setpoint latency stays bounded
# and runs do not depend on the machine's load.
MAX_ADAPTER_LAG_S = 0.03
SYNC_EVERY = 5
SYNC_TIMEOUT_S = 0.2


class SessionError(RuntimeError):
    """PX4 SITL could not be brought up; the message includes the end of PX4's log."""


class Px4Session:
    """`Px4Session(port, run_dir, build_dir)`: a context manager with `.vehicle` (a fan_core
    Vehicle) and `.step()` (one physics step of `port`, in lockstep with PX4).

    `run_dir` receives PX4's working directory and log; `build_dir` is the PX4 SITL build
    folder (None: $PX4_BUILD_DIR).
    """

    @staticmethod
    def preflight(build_dir: Path | str | None = None) -> None:
        """Check the PX4 build folder before anything flies or is written: LauncherError
        naming the missing file and the fix."""
        find_build_dir(build_dir)

    def __init__(self, port: SimulatorPort, run_dir: Path, build_dir: Path | str | None = None,
                 instance: int = 0, params: Mapping[str, float | int] | None = None,
                 vehicle_settings: MavlinkSettings | None = None,
                 bridge_settings: BridgeSettings | None = None,
                 connect_timeout_s: float = 60.0, warmup_timeout_s: float = 120.0,
                 adapter: bool = True, launch: bool = True) -> None:
        if not port.external_motors:
            raise SessionError("Px4Session needs World(scenario, external_motors=True): PX4 "
                               "drives the motors, not the in-process controller")
        self.port = port
        self.run_dir = Path(run_dir)
        self.instance = instance
        self.connect_timeout_s = connect_timeout_s
        self.warmup_timeout_s = warmup_timeout_s
        seed = port.scenario.scenario.seed
        self._bridge_settings = replace(bridge_settings or BridgeSettings(seed=seed),
                                        instance=instance)
        self._vehicle_settings = vehicle_settings or MavlinkSettings()
        self.adapter = adapter
        self.launch = launch
        self.process = Px4Process(build_dir, self.run_dir, instance, params) if launch \
            else None
        self.bridge: Px4Bridge | None = None
        self._vehicle: MavlinkVehicle | None = None
        self.adapter_stalls = 0
        self._sync_paused_until = 0

    @property
    def vehicle(self) -> MavlinkVehicle:
        if self._vehicle is None:
            raise SessionError("the session is not started: use `with Px4Session(...)`"
                               if self.adapter else "Px4Session(adapter=False) has no "
                               "vehicle: PX4 is flown from outside, over its MAVLink ports")
        return self._vehicle

    def step(self) -> None:
        """One physics step of the world in lockstep with PX4."""
        bridge = self.bridge
        assert bridge is not None, "Px4Session.step() outside `with`"
        bridge.step()
        if self._vehicle is None or bridge.steps % SYNC_EVERY or not self._vehicle.connected:
            return
        if bridge.steps < self._sync_paused_until:
            return
        if not self.vehicle.wait_for_vehicle_time(bridge.px4_time - MAX_ADAPTER_LAG_S,
                                                  SYNC_TIMEOUT_S):
            # PX4's telemetry stalled (link loss, PX4 busy): run on rather than crawl,
            # and try again after a simulated second.
            self.adapter_stalls += 1
            self._sync_paused_until = bridge.steps + round(1.0 / self.port.physics_dt)

    @property
    def armed(self) -> bool:
        """PX4 reports its motors armed (in its HIL_ACTUATOR_CONTROLS)."""
        return self.bridge is not None and self.bridge.armed

    def restart_scenario(self) -> None:
        """The world back to t = 0 (the targets' timeline restarts); PX4's clock goes on."""
        assert self.bridge is not None, "Px4Session.restart_scenario() outside `with`"
        self.port.reset()
        self.bridge.rebase()

    def start(self) -> None:
        bridge = self.bridge = Px4Bridge(self.port, self._bridge_settings)
        if not self.adapter:
            self._serve(bridge)
            return
        start = self.port.vehicle_pose().position
        v = self.port.scenario.vehicle
        settings = self._vehicle_settings.replace(
            # Fly like the in-process vehicle of the same scenario.
            climb_speed=v.takeoff_speed_mps, max_speed_xy=v.max_speed_mps,
            command_timeout_s=v.command_timeout_s,
            connection=f"udpin:127.0.0.1:{OFFBOARD_BASE_PORT + self.instance}",
            target_system=self.instance + 1,
            # PX4's local origin is where its estimator started: the vehicle's start.
            origin_enu=(float(start[0]), float(start[1]), float(start[2])))
        self._vehicle = MavlinkVehicle(settings, clock=bridge.px4_clock)
        self._serve(bridge)
        self._warm_up()
        self.port.reset()
        bridge.rebase()
        log.info("PX4 SITL ready after %.1f s of simulated warm-up", bridge.time_offset)

    def _serve(self, bridge: Px4Bridge) -> None:
        """Start PX4 (unless it was started elsewhere) and accept its connection; with
        adapter=False that is all."""
        if self.process is not None:
            self.process.start()
        try:
            bridge.accept(self.connect_timeout_s)
        except BridgeError as exc:
            raise self._failure(str(exc)) from exc

    def _warm_up(self) -> None:
        bridge, vehicle = self.bridge, self.vehicle
        assert bridge is not None
        while True:
            for _ in range(25):
                try:
                    self.step()
                except BridgeError as exc:
                    raise self._failure(str(exc)) from exc
            if vehicle.ready:
                return
            if bridge.px4_time > self.warmup_timeout_s:
                raise self._failure(
                    f"PX4 was not ready to fly after {self.warmup_timeout_s:.0f} s of simulated "
                    f"time (MAVLink connected: {vehicle.connected}; {vehicle.error or 'no error'})")
            if self.process is not None and not self.process.running:
                raise self._failure(f"PX4 exited (code {self.process.returncode})")

    def _failure(self, what: str) -> SessionError:
        if self.process is None:
            return SessionError(what)
        return SessionError(f"{what}\n--- end of {self.process.log_path} ---\n"
                            f"{self.process.log_tail()}")

    def close(self) -> None:
        if self._vehicle is not None:
            self._vehicle.close()
        if self.process is not None:
            self.process.stop()
        if self.bridge is not None:
            self.bridge.close()

    def __enter__(self) -> Px4Session:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
