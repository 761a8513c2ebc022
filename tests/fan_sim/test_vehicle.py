"""The in-process vehicle: rotor-level dynamics + cascaded controller fly like a PX4 quad."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fan_core.types import FlightMode, VelocityCommand
from fan_core.vehicle.base import VehicleError
from fan_sim.builders import scenario_from_targets, still_target
from fan_sim.scenario import Scenario
from fan_sim.vehicle.mixer import Mixer
from fan_sim.world import World, WorldError

ALTITUDE = 4.0


def hovering_world(scenario: Scenario) -> World:
    world = World(scenario, segmentation=False)
    world.vehicle.takeoff(ALTITUDE)
    while world.vehicle.mode is not FlightMode.HOLD:
        world.step()
        assert world.time < 10.0, "take-off did not reach HOLD within 10 s"
    world.step_until(world.time + 2.0)
    return world


def fly(world: World, velocity: list[float], seconds: float, yaw: float | None = None,
        yaw_rate: float = 0.0) -> np.ndarray:
    """Stream a velocity command at 50 Hz; returns rows (t, vx, vy, vz, x, y, z, yaw)."""
    rows = []
    t0 = world.time
    while world.time < t0 + seconds:
        world.vehicle.send_velocity(VelocityCommand(world.time, np.array(velocity), yaw, yaw_rate))
        world.step_until(world.time + 0.02)
        s = world.vehicle.state()
        rows.append([world.time - t0, *s.velocity, *s.position, s.yaw])
    return np.array(rows)


def test_takeoff_then_hover_holds_altitude(brick_scenario: Scenario) -> None:
    world = World(brick_scenario, segmentation=False)
    ground_z = world.vehicle.state().position[2]
    assert world.vehicle.mode is FlightMode.DISARMED
    world.vehicle.takeoff(ALTITUDE)
    assert world.vehicle.mode is FlightMode.TAKEOFF
    while world.vehicle.mode is FlightMode.TAKEOFF:
        world.step()
        assert world.time < 10.0
    assert world.vehicle.mode is FlightMode.HOLD
    start = world.vehicle.state().position.copy()
    zs, xy = [], []
    t0 = world.time
    while world.time < t0 + 10.0:
        world.step_until(world.time + 0.05)
        p = world.vehicle.state().position
        zs.append(p[2] - ground_z - ALTITUDE)
        xy.append(np.linalg.norm(p[:2] - start[:2]))
    assert np.max(np.abs(zs)) < 0.1
    assert np.max(xy) < 0.1


@pytest.mark.parametrize("world_cfg,vehicle_cfg", [
    ({"physics_rate_hz": 500.0, "control_rate_hz": 250.0}, {}),
    ({"physics_rate_hz": 1000.0, "control_rate_hz": 500.0}, {"motor_time_constant_s": 0.0}),
])
def test_other_rates_and_no_motor_lag_still_fly(world_cfg: dict, vehicle_cfg: dict) -> None:
    sc = scenario_from_targets([still_target("brick", "brick", [0.0, 0.0])],
                               world=world_cfg, vehicle=vehicle_cfg)
    world = hovering_world(sc)
    assert world.physics_dt == pytest.approx(1.0 / world_cfg["physics_rate_hz"])
    assert world.control_dt == pytest.approx(1.0 / world_cfg["control_rate_hz"])
    z0 = world.vehicle.state().position[2]
    rows = fly(world, [2.0, 0.0, 0.0], 4.0)
    t90 = rows[np.argmax(rows[:, 1] >= 1.8), 0]
    assert t90 <= 2.0 and rows[:, 1].max() <= 2.4
    assert np.max(np.abs(rows[:, 6] - z0)) < 0.15


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, -0.8)])
def test_velocity_step_response(brick_scenario: Scenario, direction: tuple[float, float]) -> None:
    """90 % of the commanded speed within 2 s, at most 20 % overshoot, altitude kept."""
    world = hovering_world(brick_scenario)
    z0 = world.vehicle.state().position[2]
    speed = 2.0
    cmd = [speed * direction[0], speed * direction[1], 0.0]
    rows = fly(world, cmd, 6.0, yaw=math.pi / 2)
    along = rows[:, 1:3] @ np.array(direction)
    across = rows[:, 1:3] @ np.array([-direction[1], direction[0]])
    t90 = rows[np.argmax(along >= 0.9 * speed), 0]
    assert along.max() >= 0.9 * speed and t90 <= 2.0
    assert along.max() <= 1.2 * speed
    assert abs(along[-1] - speed) < 0.05  # settled
    assert np.max(np.abs(across)) < 0.1
    assert np.max(np.abs(rows[:, 6] - z0)) < 0.15


def test_vertical_velocity_and_yaw(brick_scenario: Scenario) -> None:
    world = hovering_world(brick_scenario)
    rows = fly(world, [0.0, 0.0, 1.0], 3.0, yaw=1.0)
    assert abs(rows[-1, 3] - 1.0) < 0.05
    assert abs(rows[-1, 7] - 1.0) < 0.02
    rows = fly(world, [0.0, 0.0, 0.0], 4.0, yaw=None, yaw_rate=0.5)
    turned = (rows[-1, 7] - 1.0 + math.pi) % (2 * math.pi) - math.pi
    assert abs(turned - 0.5 * 4.0) < 0.3
    # A heading on the far side of +-pi is reached the short way round.
    rows = fly(world, [0.0, 0.0, 0.0], 5.0, yaw=-math.pi + 0.1)
    assert abs((rows[-1, 7] + math.pi - 0.1 + math.pi) % (2 * math.pi) - math.pi) < 0.02


def test_command_timeout_hovers(brick_scenario: Scenario) -> None:
    world = hovering_world(brick_scenario)
    fly(world, [2.0, 0.0, 0.0], 3.0)
    # The stream stops: after the 0.5 s timeout the vehicle brakes and hovers.
    world.step_until(world.time + 4.0)
    s = world.vehicle.state()
    assert s.mode is FlightMode.HOLD  # the contract: a stale command becomes a hover (HOLD)
    assert np.linalg.norm(s.velocity) < 0.05
    p = s.position.copy()
    world.step_until(world.time + 2.0)
    assert np.linalg.norm(world.vehicle.state().position - p) < 0.05


def test_hold_and_land(brick_scenario: Scenario) -> None:
    world = hovering_world(brick_scenario)
    fly(world, [1.0, 1.0, 0.0], 2.0)
    world.vehicle.hold()
    assert world.vehicle.mode is FlightMode.HOLD
    world.step_until(world.time + 4.0)
    assert np.linalg.norm(world.vehicle.state().velocity) < 0.05
    world.vehicle.land()
    assert world.vehicle.mode is FlightMode.LANDING
    while world.vehicle.mode is FlightMode.LANDING:
        world.step_until(world.time + 0.1)
        assert world.time < 40.0
    assert world.vehicle.mode is FlightMode.LANDED
    assert world.vehicle.state().position[2] < 0.2
    assert np.all(world.motor_commands() == 0.0)


@pytest.mark.parametrize("height", [0.4, 1.0, 2.0])
def test_lands_on_what_is_below(brick_scenario: Scenario, height: float) -> None:
    """Landing over a box (a bridge's deck, a tunnel's roof): touchdown on its top, at
    any height, not a descent that never ends."""
    data = brick_scenario.model_dump(mode="json")
    data.pop("source", None)
    x, y = data["vehicle"]["start"]
    data["occluders"] = [{"type": "box", "name": "box", "position": [x + 1.0, y],
                          "size": [1.5, 1.5, height]}]
    world = hovering_world(Scenario.model_validate(data))
    fly(world, [1.0, 0.0, 0.0], 1.0)
    world.vehicle.hold()
    world.step_until(world.time + 3.0)
    world.vehicle.land()
    while world.vehicle.mode is FlightMode.LANDING:
        world.step_until(world.time + 0.1)
        assert world.time < 40.0, "no touchdown"
    assert world.vehicle.mode is FlightMode.LANDED
    assert world.vehicle.state().position[2] == pytest.approx(height, abs=0.2)


def test_requests_refused_on_the_ground(brick_scenario: Scenario) -> None:
    world = World(brick_scenario, segmentation=False)
    with pytest.raises(VehicleError, match="take off first"):
        world.vehicle.send_velocity(VelocityCommand(0.0, np.zeros(3)))
    with pytest.raises(VehicleError, match="takeoff"):
        world.vehicle.hold()
    with pytest.raises(WorldError, match="external_motors=True"):
        world.set_motor_commands([0.5] * 4)


def test_speed_is_clamped(brick_scenario: Scenario) -> None:
    world = hovering_world(brick_scenario)
    rows = fly(world, [20.0, 0.0, 0.0], 6.0)
    assert rows[-1, 1] == pytest.approx(brick_scenario.vehicle.max_speed_mps, abs=0.1)


def test_mixer_allocation_matches_geometry(brick_scenario: Scenario) -> None:
    world = World(brick_scenario, segmentation=False)
    params = world.vehicle.params
    assert params.mass_kg == pytest.approx(1.5)
    assert params.hover_command == pytest.approx(0.5, abs=1e-3)
    mixer = Mixer.from_params(params)
    u = np.array(mixer.mix(0.0, 0.0, 0.0, params.mass_kg * params.gravity))
    assert np.allclose(u, 0.5, atol=1e-3)
    tau = (0.3, -0.2, 0.05)
    f = np.array(mixer.mix(*tau, 14.0)) * params.max_thrust_n
    xy = np.array(params.rotor_xy)
    assert np.sum(xy[:, 1] * f) == pytest.approx(tau[0], abs=1e-6)
    assert np.sum(-xy[:, 0] * f) == pytest.approx(tau[1], abs=1e-6)
    assert np.sum(np.array(params.rotor_km) * f) == pytest.approx(tau[2], abs=1e-6)
    assert np.sum(f) == pytest.approx(14.0, abs=1e-6)
    # Saturated yaw gives way: roll/pitch and thrust are kept, commands stay in [0, 1].
    f = np.array(mixer.mix(0.3, 0.0, 5.0, 14.0))
    assert np.all((f >= 0) & (f <= 1))
    assert np.sum(xy[:, 1] * f * params.max_thrust_n) == pytest.approx(0.3, abs=1e-6)


def test_rotor_geometry_is_px4_iris(brick_scenario: Scenario) -> None:
    """PX4's 10016_none_iris rotor table (FRD; docs/px4.md, scenes/quadrotor.xml) in FLU:
    y negated."""
    world = World(brick_scenario, segmentation=False)
    params = world.vehicle.params
    frd = [(0.1515, 0.245, "ccw"), (-0.1515, -0.1875, "ccw"), (0.1515, -0.245, "cw"),
           (-0.1515, 0.1875, "cw")]
    for (x, y, spin), (fx, fy), km in zip(frd, params.rotor_xy, params.rotor_km, strict=True):
        assert (fx, fy) == pytest.approx((x, -y))
        # Yaw torque about up is -KM*T with KM = +0.05 for CCW rotors, -0.05 for CW.
        assert km == pytest.approx(-0.05 if spin == "ccw" else 0.05)


def test_external_motors_thrust_spin_and_imu(brick_scenario: Scenario) -> None:
    """The bridge's view: motor commands in PX4 order move the body the right way, and
    the IMU reads specific force in FLU."""
    world = World(brick_scenario, external_motors=True, segmentation=False)
    with pytest.raises(WorldError, match="no in-process vehicle"):
        _ = world.vehicle
    world.step_until(0.5)
    imu = world.imu()
    assert imu.accel[2] == pytest.approx(9.81, abs=0.05)  # at rest: +g on body z (FLU)
    assert np.allclose(imu.quaternion, [1, 0, 0, 0], atol=1e-6)
    assert imu.mag[1] > 0.0 and imu.mag[2] < 0.0  # facing east: north is to the left
    # All four at 0.6 (hover is 0.5): climbs at 0.2 g.
    world.set_motor_commands([0.6] * 4)
    world.step_until(1.5)
    imu = world.imu()
    assert imu.position[2] > 0.2 and imu.velocity[2] > 0.0
    assert imu.accel[2] == pytest.approx(0.6 / 0.5 * 9.81, abs=0.3)
    assert np.linalg.norm(imu.gyro) < 1e-3
    # CW rotors (3, 4) up by the same thrust as CCW (1, 2) go down, with roll and pitch
    # balanced by the lever arms (front pair at +-0.245 m, rear pair at +-0.1875 m).
    d = 0.05
    world.set_motor_commands([0.6 - d, 0.6 - d * 0.245 / 0.1875, 0.6 + d,
                              0.6 + d * 0.245 / 0.1875])
    world.step_until(2.0)
    gyro = world.imu().gyro
    assert gyro[2] > 0.2 and abs(gyro[2]) > 5 * np.linalg.norm(gyro[:2])
    # Front rotors (1, 3) faster: the nose rises, a negative rate about FLU y.
    world.reset()
    world.set_motor_commands([0.62, 0.58, 0.62, 0.58])
    world.step_until(0.6)
    assert world.imu().gyro[1] < -0.1
    # Right rotors (1, 4) faster: the right side rises (left wing down), a negative rate
    # about FLU x (x forward: a positive rate lifts the left side).
    world.reset()
    world.set_motor_commands([0.62, 0.58, 0.58, 0.62])
    world.step_until(0.6)
    assert world.imu().gyro[0] < -0.1
