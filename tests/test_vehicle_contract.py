"""The `Vehicle` contract (fan_core/vehicle/base.py) checked against every adapter: the
in-process SimVehicle (fan_sim World), the KinematicVehicle, the MavlinkVehicle against a
scripted PX4 over loopback UDP, and PX4 SITL when PX4_BUILD_DIR is set.

Each adapter runs behind a `Rig` that advances its clock (simulated time, the fake PX4's
time, PX4's lockstep time); the assertions are the same numbers for all of them. Lives
outside tests/fan_core because the SimVehicle needs fan_sim.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from fan_core.types import FlightMode, VehicleState, VelocityCommand
from fan_core.vehicle.base import Vehicle, VehicleError
from fan_core.vehicle.kinematic import KinematicVehicle
from fan_core.vehicle.mavlink import MavlinkSettings, MavlinkVehicle
from tests.fan_core.vehicle.fake_px4 import FakePx4, lockstep_clock

os.environ.setdefault("MUJOCO_GL", "egl")

ALTITUDE = 2.0
ALTITUDE_TOLERANCE = 0.3  # m: each adapter's own tolerance is tighter
COMMAND_RATE_HZ = 20.0


class Rig:
    """An adapter and the means to advance its clock."""

    vehicle: Vehicle
    has_link = False
    name = "rig"

    def now(self) -> float:
        return self.vehicle.state().timestamp

    def advance(self, seconds: float) -> None:
        raise NotImplementedError

    def cut_link(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self.vehicle.close()

    # -- helpers on top of advance()

    def advance_until(self, done: Callable[[VehicleState], bool], timeout_s: float,
                      step_s: float = 0.1) -> bool:
        end = self.now() + timeout_s
        while self.now() < end:
            if done(self.vehicle.state()):
                return True
            self.advance(step_s)
        return done(self.vehicle.state())

    def stream(self, velocity: tuple[float, float, float], seconds: float) -> None:
        """Send `velocity` (ENU) at COMMAND_RATE_HZ for `seconds` of the vehicle's clock."""
        end = self.now() + seconds
        while self.now() < end:
            self.vehicle.send_velocity(VelocityCommand(self.now(), np.array(velocity),
                                                       yaw=None, yaw_rate=0.0))
            self.advance(1.0 / COMMAND_RATE_HZ)


class KinematicRig(Rig):
    name = "kinematic"

    def __init__(self) -> None:
        self.vehicle = self.kinematic = KinematicVehicle()

    def advance(self, seconds: float) -> None:
        for _ in range(max(1, round(seconds / 0.01))):
            self.kinematic.step(0.01)


class SimRig(Rig):
    name = "sim"

    def __init__(self) -> None:
        from fan_sim.builders import scenario_from_targets, still_target
        from fan_sim.world import World

        scenario = scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])])
        self.world = World(scenario, segmentation=False)
        self.vehicle = self.world.vehicle

    def advance(self, seconds: float) -> None:
        self.world.step_until(self.world.time + seconds)

    def close(self) -> None:
        self.world.close()


class MavlinkRig(Rig):
    """The adapter's clock is the fake PX4's simulated time (lockstep), 4x real time."""

    name = "mavlink"
    has_link = True

    def __init__(self) -> None:
        holder: dict[str, FakePx4] = {}
        self.mavlink = MavlinkVehicle(MavlinkSettings(connection="udpin:127.0.0.1:0"),
                                      clock=lockstep_clock(holder))
        self.vehicle = self.mavlink
        address = self.mavlink.local_address
        assert address is not None
        self.peer = holder["peer"] = FakePx4(address[1], speed=4.0)
        assert self.mavlink.wait_for_vehicle_time(0.3, timeout_s=10.0)

    def now(self) -> float:
        return self.peer.sim_time()

    def advance(self, seconds: float) -> None:
        end = self.peer.sim_time() + seconds
        deadline = time.monotonic() + 10.0 + 2.0 * seconds
        while self.peer.sim_time() < end:
            assert time.monotonic() < deadline, "the fake PX4 stopped advancing"
            time.sleep(0.002)
        if not self.mavlink.link_lost:  # let the adapter's thread catch up with the fake
            self.mavlink.wait_for_vehicle_time(end - 0.02, timeout_s=2.0)

    def cut_link(self) -> None:
        self.peer.heartbeats = False

    def close(self) -> None:
        self.mavlink.close()
        self.peer.close()


class Px4Rig(Rig):
    """PX4 SITL in lockstep with the MuJoCo world (needs PX4_BUILD_DIR)."""

    name = "px4"
    has_link = False  # PX4's heartbeats cannot be cut from here

    def __init__(self, run_dir: Path) -> None:
        from fan_sim.builders import scenario_from_targets, still_target
        from fan_sim.world import World
        from sitl.session import Px4Session

        scenario = scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])])
        self.world = World(scenario, external_motors=True, segmentation=False)
        self.session = Px4Session(self.world, run_dir, os.environ["PX4_BUILD_DIR"])
        self.session.__enter__()
        self.vehicle = self.session.vehicle

    def now(self) -> float:
        return self.world.time

    def advance(self, seconds: float) -> None:
        end = self.world.time + seconds
        while self.world.time < end:
            self.session.step()

    def close(self) -> None:
        self.session.__exit__(None, None, None)
        self.world.close()


RIGS = [
    pytest.param("sim", id="sim"),
    pytest.param("kinematic", id="kinematic"),
    pytest.param("mavlink", id="mavlink"),
    pytest.param("px4", id="px4", marks=[
        pytest.mark.px4,
        pytest.mark.skipif(not os.environ.get("PX4_BUILD_DIR"),
                           reason="set PX4_BUILD_DIR to a PX4 SITL build folder to run")]),
]


@pytest.fixture(params=RIGS)
def rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Rig]:
    kind = request.param
    made: Rig
    if kind == "sim":
        made = SimRig()
    elif kind == "kinematic":
        made = KinematicRig()
    elif kind == "mavlink":
        made = MavlinkRig()
    else:
        made = Px4Rig(tmp_path / "px4")
    try:
        yield made
    finally:
        made.close()


def airborne(rig: Rig) -> float:
    """Take off to ALTITUDE and wait for HOLD; returns the ground height."""
    ground = float(rig.vehicle.state().position[2])
    rig.vehicle.takeoff(ALTITUDE)
    assert rig.vehicle.state().mode is FlightMode.TAKEOFF
    assert rig.advance_until(lambda s: s.mode is FlightMode.HOLD, 20.0), \
        getattr(rig.vehicle, "error", None)
    return ground


def test_takeoff_reaches_hold_at_altitude(rig: Rig) -> None:
    ground = airborne(rig)
    assert rig.vehicle.state().position[2] - ground == pytest.approx(ALTITUDE,
                                                                     abs=ALTITUDE_TOLERANCE)
    rig.advance(2.0)
    state = rig.vehicle.state()
    assert state.mode is FlightMode.HOLD
    assert state.position[2] - ground == pytest.approx(ALTITUDE, abs=ALTITUDE_TOLERANCE)
    assert np.linalg.norm(state.velocity) < 0.3


def test_velocity_commands_move_it(rig: Rig) -> None:
    airborne(rig)
    start = rig.vehicle.state().position.copy()
    rig.stream((1.0, 0.0, 0.0), 3.0)  # 1 m/s east for 3 s
    state = rig.vehicle.state()
    assert state.mode is FlightMode.VELOCITY
    moved = state.position - start
    assert 1.8 < moved[0] < 3.3, moved  # 3 m less the time to accelerate
    assert abs(moved[1]) < 0.5 and abs(moved[2]) < 0.5
    assert state.velocity[0] == pytest.approx(1.0, abs=0.3)


def test_a_stale_command_becomes_a_hover(rig: Rig) -> None:
    airborne(rig)
    rig.stream((1.0, 0.0, 0.0), 1.5)
    # No command for longer than any adapter's timeout (0.5 s) plus time to brake.
    assert rig.advance_until(lambda s: s.mode is FlightMode.HOLD, 1.0)
    rig.advance(2.0)
    state = rig.vehicle.state()
    assert state.mode is FlightMode.HOLD
    assert np.linalg.norm(state.velocity[:2]) < 0.2
    here = state.position.copy()
    rig.advance(1.0)
    assert np.linalg.norm(rig.vehicle.state().position - here) < 0.2


def test_a_planned_command_is_flown_along_its_plan(rig: Rig) -> None:
    """One command, east at 1 m/s turning north over 2 s: flown for its plan's length
    (four times the stale-command timeout), then stale like any other."""
    airborne(rig)
    start = rig.vehicle.state().position.copy()
    turn = np.linspace(0.1, 1.0, 10)
    plan = np.column_stack([1.0 - turn, turn, np.zeros(10)])  # 10 x 0.2 s
    rig.vehicle.send_velocity(VelocityCommand(rig.now(), np.array([1.0, 0.0, 0.0]), yaw=None,
                                              plan=plan, plan_step_s=0.2))
    rig.advance(1.8)
    state = rig.vehicle.state()
    assert state.mode is FlightMode.VELOCITY
    assert state.velocity[1] > 0.5 and state.velocity[1] > state.velocity[0], state.velocity
    moved = state.position - start
    assert moved[0] > 0.4 and moved[1] > 0.3, moved
    assert rig.advance_until(lambda s: s.mode is FlightMode.HOLD, 2.0)


def test_land_ends_landed_or_disarmed(rig: Rig) -> None:
    ground = airborne(rig)
    rig.vehicle.land()
    assert rig.advance_until(lambda s: s.mode is FlightMode.LANDING, 1.0)
    rig.vehicle.send_velocity(VelocityCommand(rig.now(), np.array([1.0, 0.0, 0.0])))
    assert rig.vehicle.state().mode is FlightMode.LANDING  # ignored while landing
    assert rig.advance_until(
        lambda s: s.mode in (FlightMode.LANDED, FlightMode.DISARMED), 20.0)
    assert rig.vehicle.state().position[2] - ground < 0.1


def test_link_loss_is_failsafe(rig: Rig) -> None:
    if not rig.has_link:
        pytest.skip(f"{rig.name}: no link to lose")
    airborne(rig)
    rig.cut_link()
    assert rig.advance_until(lambda s: s.mode is FlightMode.FAILSAFE, 5.0)
    rig.vehicle.send_velocity(VelocityCommand(rig.now(), np.array([1.0, 0.0, 0.0])))
    rig.advance(0.5)
    assert rig.vehicle.state().mode is FlightMode.FAILSAFE  # latched, commands ignored


BAD_COMMANDS = [
    ("velocity[0]", (math.nan, 0.0, 0.0), None, 0.0),
    ("velocity[1]", (0.5, math.inf, 0.0), None, 0.0),
    ("velocity[2]", (0.5, 0.0, -math.inf), None, 0.0),
    ("yaw", (0.5, 0.0, 0.0), math.nan, 0.0),
    ("yaw_rate", (0.5, 0.0, 0.0), None, math.nan),
]


def test_non_finite_commands_are_refused_and_the_last_one_stays(rig: Rig) -> None:
    airborne(rig)
    rig.stream((0.5, 0.0, 0.0), 1.5)
    for field, velocity, yaw, yaw_rate in BAD_COMMANDS:
        command = VelocityCommand(rig.now(), np.array(velocity), yaw=yaw, yaw_rate=yaw_rate)
        with pytest.raises(VehicleError, match=field.replace("[", r"\[")):
            rig.vehicle.send_velocity(command)
        rig.stream((0.5, 0.0, 0.0), 0.1)
    rig.advance(0.1)
    state = rig.vehicle.state()
    assert state.mode is FlightMode.VELOCITY
    assert np.all(np.isfinite(state.position)) and np.all(np.isfinite(state.velocity))
    assert state.velocity[0] == pytest.approx(0.5, abs=0.2)  # still flying the valid one


def test_on_the_ground_commands_are_refused_and_land_does_nothing(rig: Rig) -> None:
    rig.advance(0.5)
    assert rig.vehicle.state().mode is FlightMode.DISARMED
    with pytest.raises(VehicleError, match="ground"):
        rig.vehicle.send_velocity(VelocityCommand(rig.now(), np.array([1.0, 0.0, 0.0])))
    with pytest.raises(VehicleError, match="ground"):
        rig.vehicle.hold()
    rig.vehicle.land()
    rig.advance(1.0)
    assert rig.vehicle.state().mode is FlightMode.DISARMED
    for altitude in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(VehicleError, match="altitude"):
            rig.vehicle.takeoff(altitude)
    assert rig.vehicle.state().mode is FlightMode.DISARMED
